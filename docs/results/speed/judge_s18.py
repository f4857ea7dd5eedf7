"""Judge cascades on the time-to-solve benchmark's task (composition_task(("obstacle",)): the plugin's
default, non-terminating obstacle), 200 episodes, seed 1000, and on their own training task."""

import sys

import torch

from calnet_core.apps.composition import composition_task
from calnet_core.cascade.chain import load_cascade
from calnet_core.cascade.evaluate import evaluate

torch.set_num_threads(1)
for path in sys.argv[1:]:
    c = load_cascade(path)
    judged = evaluate(c, composition_task(("obstacle",)), episodes=200, seed=1000).clean_success.rate
    own = evaluate(c, episodes=200, seed=1000).clean_success.rate
    print(f"{path}: judged (default obstacle) {judged:.1%}, own training task {own:.1%}")
