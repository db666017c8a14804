"""Data: reading nuScenes-format datasets, ground truth, synthetic data, training datasets.

* ``nuscenes``: ``NuScenesReader`` (key frames, calibration, poses, splits), giving
  ``sample_record.SampleRecord`` s (``records_cache`` keeps them on disk).
* ``map_gt``: the reference's ground-truth extraction from the map expansion.
* ``dataset``: ``MapDataset`` and ``collate`` (the network's samples, contract 1).
* ``dense_targets``: MapTRv2's BEV/PV segmentation and depth targets (``dense_preview``:
  their picture).
* ``augment``: the random augmentations of training (the deterministic preprocessing is the
  network's, ``maptr_ros.camera.preprocess``).
* ``image_cache``: the disk cache of scaled images.
* ``synth``: the synthetic nuScenes-format generator.
* ``cli``: ``maptr-gt`` and ``maptr-synth``.

Submodules are imported explicitly (``from maptr_ros.data.dataset import MapDataset``) so that
reading ground truth does not pull in torch.
"""
