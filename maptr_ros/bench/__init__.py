"""Benchmarks: scripts that print figures (never timed unit tests).

* ``inference``: ``maptr-bench``, the execution paths and their stages side by side.
* ``machine_peaks``, ``roofline``: this machine's measured compute and memory peaks, and
  each stage's place under them.
* ``evaluator``: the Chamfer-AP evaluator's speed.
* ``flops``: the network's multiply-accumulates per stage.
* ``tracking``: the element tracker's cost per set, and its ids on recorded outputs.
"""
