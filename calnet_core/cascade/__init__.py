"""Cascades of modules: the chain, the assembler, module ordering and evaluation."""

from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.chain import Binding, Cascade, FlatPolicy, load_cascade, load_policy
from calnet_core.cascade.evaluate import EvalReport, evaluate, record_video

__all__ = ["Binding", "Cascade", "EvalReport", "FlatPolicy", "assemble", "evaluate", "load_cascade", "load_policy", "record_video"]
