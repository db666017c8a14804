"""File formats every layer reads and writes: the reference implementation's ground-truth
and results JSON (``reference_json``) and its fast ``"pts"`` array reader (``pts_reader``)."""
