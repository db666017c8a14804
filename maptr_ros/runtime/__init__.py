"""Running a trained network: the ``Predictor`` and the execution paths it chooses from.

* ``predictor``: ``Predictor`` (checkpoint to map elements) and ``resolve_path``.
* ``inference``: ``InferenceModel``, the network prepared for one backend and precision.
* ``execution_path``: which backend and precision the ``auto`` choices take on a device.
* ``quantize``: the int8 backbone and neck (CPU); ``int8_calibration``: its calibration,
  cached per checkpoint, on frames the caller supplies.
* ``cpu_features``: this CPU's instruction-set features, detected at run time.
* ``stage_timer``: per-stage wall times of one prediction.
"""
