"""Cascades of modules: the chain, the assembler, module ordering and evaluation."""
