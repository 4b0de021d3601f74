"""Meta-World task table: language instructions and the CW10 order.

Meta-World ships no language. The table lives in metaworld_tasks.json (read by stellar-sim in
Rust too): the instructions are the first sentence of each task's entry in Meta-World's
documentation, docs/benchmark/task_descriptions.md (Farama-Foundation/Metaworld), mapped to the
v3 environment names; the documentation's wording is kept as written.
"""

import json
import os

with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "metaworld_tasks.json")) as f:
    _TABLE = json.load(f)

# Continual World's CW10 sequence (awarelab/continual_world, continualworld/tasks.py), v3 names.
CW10 = _TABLE["cw10"]

INSTRUCTIONS = _TABLE["instructions"]
