"""The PyTorch dataset of MapTR training and evaluation on nuScenes-format data.

A sample (contract 1) is a dict:

* ``images``: float32 ``(N_cam, 3, H, W)``, normalised RGB, scaled by ``image_scale`` and
  zero-padded (bottom, right) to multiples of ``pad_divisor`` (192x320 by default).
* ``lidar2img``: float32 ``(N_cam, 4, 4)``, BEV frame to pixels of the padded images.
* ``camera_mask``: bool ``(N_cam,)``, False for dropped cameras (their image is zero).
* ``gt_labels``: int64 ``(M,)`` class ids.
* ``gt_pts``: float32 ``(M, P_max, 20, 2)``, every equivalent order of each element,
  normalised BEV coordinates (resampled, clamped to the range); padded orders hold
  ``PERMUTATION_FILL``.
* ``gt_perm_mask``: bool ``(M, P_max)``, True for real orders.
* ``gt_elements``: list of ``MapElement``, raw vertices in metres (for evaluation).
* ``sample_token``: str.

With ``dense_targets`` (a ``maptr_ros.data.dense_targets.DenseTargetConfig``; off by default,
and then nothing of it is computed), MapTRv2's dense targets, on the grids the config names
(the network's), for the images as the sample holds them:

* ``gt_bev_seg``: uint8 ``(C, bev_h, bev_w)``, 1 on the map elements of class ``c``
  (lines about 1 m wide; row 0 at the rear, as the network's BEV grid).
* ``gt_pv_seg``: uint8 ``(N_cam, C, Hf, Wf)``, 1 where an element lies in an image feature
  cell.
* ``gt_depth``: float32 ``(N_cam, Hf, Wf)``, metres, the nearest ``LIDAR_TOP`` point's depth
  in each feature cell, 0 where no point falls (the loss ignores those).

``C`` is ``maptr_ros.classes.NUM_CLASSES``; cameras with ``camera_mask`` False get zeros.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.preprocess import (
    PIXEL_MEAN,
    PIXEL_STD,
    lidar2img_matrix,
    network_image_size,
    normalized_batch,
    scaled_size,
)
from maptr_ros.can_bus import can_bus_of_track
from maptr_ros.data.augment import (
    AugmentConfig,
    camera_appearance,
    camera_source_image,
    grid_mask,
    perturb_extrinsics,
    photometric_distortion,
)
from maptr_ros.data.dense_targets import DenseTargetConfig, sample_targets
from maptr_ros.data.image_cache import ImageCache, default_cache_root, read_rgb
from maptr_ros.data.nuscenes import ALL_SPLIT, NuScenesReader
from maptr_ros.data.sample_record import SampleRecord
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE, normalize_bev
from maptr_ros.geometry import (
    NUM_POINTS,
    PermutationGroup,
    max_permutations,
    padded_permutation_group,
    resample_polyline,
)

if TYPE_CHECKING:
    from maptr_ros.model.config import MapTRConfig


def element_targets(
    elements: Sequence[MapElement],
    group: PermutationGroup | str = PermutationGroup.FULL,
    num_points: int = NUM_POINTS,
    pc_range: Sequence[float] = PC_RANGE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Training targets of a sample's elements.

    Each element is resampled to ``num_points`` points by arc length, clamped to the range,
    normalised, and expanded to its permutation group.

    Returns:
        labels ``(M,)`` int64, pts ``(M, P_max, num_points, 2)`` float32 normalised, and
        perm_mask ``(M, P_max)`` bool.
    """
    p_max = max_permutations(num_points, group)
    labels = np.array([e.class_id for e in elements], dtype=np.int64)
    pts = np.zeros((len(elements), p_max, num_points, 2), dtype=np.float32)
    mask = np.zeros((len(elements), p_max), dtype=bool)
    lo, hi = np.array(pc_range[:2]), np.array(pc_range[3:5])
    for i, e in enumerate(elements):
        res = np.clip(resample_polyline(e.pts_bev[:, :2], num_points), lo, hi)
        pts[i], mask[i] = padded_permutation_group(normalize_bev(res, pc_range), e.closed, group)
    return labels, pts, mask


class MapDataset(Dataset):
    """Key-frame samples of a nuScenes-format dataset as network inputs and targets.

    Args:
        dataroot: the dataset folder.
        version: the table folder's name (``v1.0-mini``, ...).
        split: a split name (``maptr_ros.data.nuscenes``) or ``all``.
        image_scale: image scale factor (0.2: 1600x900 -> 320x180), relative to the stored
            images (a synthetic dataset written at scale 0.2 needs 1.0, or ``image_size``).
        image_size: ``(width, height)`` every image is resized to, whatever its stored size
            (overrides ``image_scale``; the projections follow per axis).
        fit_size: a network input ``(H, W)`` each camera's images are fitted into, aspect
            kept, as the ``Predictor`` fits them (``network_image_size``: cameras of any
            resolution; overrides ``image_scale`` and ``image_size``), and padded to it.
            Training and evaluation pass the network config's ``input_size``.
        resize_filter: how images are scaled (``maptr_ros.camera.preprocess.resize_image``;
            pass the network config's).
        pad_divisor: images are padded to multiples of this.
        pixel_mean: normalisation mean, RGB, 0-255.
        pixel_std: normalisation std, RGB, 0-255.
        camera_names: which cameras, in which order (channels of the dataset: the nuScenes
            six, or a rig's for a dataset of ``maptr-synth --rig``).
        permutation_group: ``full`` (paper), ``v2`` (reference) or ``fixed``.
        train: training sample: random augmentations (``AugmentConfig()``) unless
            ``augment`` says otherwise.
        augment: the augmentations to apply, train or not (None: defaults when ``train``,
            none otherwise). Pass e.g. extrinsic noise alone for a robustness evaluation.
        cache_dir: cache folder: scaled images under ``images/``, the sample records and
            ground truth under ``records/`` (None: ``image_cache.default_cache_root()``).
        use_cache: False decodes and scales every image each time and reads the tables and
            the maps afresh.
        fast_jpeg: decode JPEGs at a reduced size where the target allows (faster cache
            building; pixels differ slightly from ``prepare_inputs`` on full decodes).
        pc_range: the perception range.
        preload_gt: extract every sample's ground truth when the dataset is built (once, in
            the main process, so that data-loader workers need no map); else on first use.
        verbose: progress bars while reading the tables and the ground truth.
        dense_targets: add MapTRv2's dense targets (module docstring) on these grids; build
            it from the network config, ``DenseTargetConfig.for_network(model_config)``.
            None (the default) adds none and costs nothing.
    """

    def __init__(
        self,
        dataroot: str | Path,
        version: str,
        split: str = ALL_SPLIT,
        image_scale: float = 0.2,
        image_size: tuple[int, int] | None = None,
        fit_size: tuple[int, int] | None = None,
        resize_filter: str = "area",
        pad_divisor: int = 32,
        pixel_mean: Sequence[float] = PIXEL_MEAN,
        pixel_std: Sequence[float] = PIXEL_STD,
        camera_names: Sequence[str] = CAMERA_NAMES,
        permutation_group: PermutationGroup | str = PermutationGroup.FULL,
        train: bool = False,
        augment: AugmentConfig | None = None,
        cache_dir: str | Path | None = None,
        use_cache: bool = True,
        fast_jpeg: bool = False,
        pc_range: Sequence[float] = PC_RANGE,
        preload_gt: bool = True,
        verbose: bool = False,
        dense_targets: DenseTargetConfig | None = None,
    ) -> None:
        root = Path(cache_dir) if cache_dir is not None else default_cache_root()
        self.reader = NuScenesReader(
            dataroot,
            version,
            split,
            camera_names,
            verbose=verbose,
            cache_dir=root / "records" if use_cache else None,
        )
        self.image_scale = float(image_scale)
        self.image_size = tuple(int(v) for v in image_size) if image_size is not None else None
        self.fit_size = tuple(int(v) for v in fit_size) if fit_size is not None else None
        self.resize_filter = resize_filter
        self.pad_divisor = int(pad_divisor)
        self.pixel_mean = tuple(float(v) for v in pixel_mean)
        self.pixel_std = tuple(float(v) for v in pixel_std)
        self.permutation_group = PermutationGroup(permutation_group)
        self.train = train
        self.augment = augment if augment is not None else (AugmentConfig() if train else None)
        self.cache = ImageCache(root / "images", enabled=use_cache, fast_jpeg=fast_jpeg)
        self.pc_range = tuple(pc_range)
        self.dense_targets = dense_targets
        self._gt: dict[int, list[MapElement]] = {}
        self._rng: tuple[int, np.random.Generator] | None = None
        if preload_gt:
            gt = self.reader.ground_truth(self.pc_range, progress=verbose)
            self._gt = {i: gt[rec.sample_token] for i, rec in enumerate(self.reader)}
            self.reader.clear_maps()  # workers then need no copy of the maps

    @classmethod
    def for_network(
        cls,
        dataroot: str | Path,
        version: str,
        split: str,
        network: MapTRConfig,
        **options: Any,
    ) -> MapDataset:
        """The dataset as ``network`` sees it: its cameras, input size, resize filter,
        normalisation and BEV range; ``options`` are the other keyword arguments."""
        return cls(
            dataroot,
            version,
            split,
            fit_size=network.input_size,  # whatever size the dataset stores
            resize_filter=network.resize_filter,
            pixel_mean=network.pixel_mean,
            pixel_std=network.pixel_std,
            camera_names=network.camera_names,
            pc_range=network.pc_range,
            **options,
        )

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras of every sample, in order."""
        return self.reader.camera_names

    @property
    def records(self) -> list[SampleRecord]:
        """The samples' records, in dataset order."""
        return self.reader.records

    def __len__(self) -> int:
        return len(self.reader)

    def ground_truth(self, index: int) -> list[MapElement]:
        """Raw ground-truth elements of a sample (extracted once, then kept in memory)."""
        if index not in self._gt:
            self._gt[index] = self.reader.map_elements(self.reader[index], self.pc_range)
        return self._gt[index]

    def network_size(self, stored_size: tuple[int, int]) -> tuple[int, int]:
        """``(width, height)`` a camera's images of ``stored_size`` have in a sample."""
        if self.fit_size is not None:
            return network_image_size(stored_size, self.fit_size)
        return self.image_size or scaled_size(*stored_size, self.image_scale)

    def reseed(self, seed: int) -> None:
        """Seed the augmentation generator of this process (the trainer does it per sample,
        so that augmentation, and so a resumed run, does not depend on the worker layout)."""
        self._rng = (os.getpid(), np.random.default_rng(seed))

    def _generator(self) -> np.random.Generator:
        # One generator per process, seeded from torch so that workers differ and
        # torch.manual_seed makes runs repeatable.
        if self._rng is None or self._rng[0] != os.getpid():
            self._rng = (os.getpid(), np.random.default_rng(torch.initial_seed() % 2**63))
        return self._rng[1]

    def can_bus(self, index: int) -> np.ndarray:
        """The sample's ``can_bus`` (18,) (``maptr_ros.can_bus``): its ego pose, with velocity,
        acceleration and rotation rate from the up to two key frames before it in its scene
        (at rest on a scene's first key frame)."""
        records = self.reader.records
        track = [records[index]]
        for back in (1, 2):
            prev = index - back
            if prev < 0 or records[prev].scene_name != track[0].scene_name:
                break
            track.insert(0, records[prev])
        return can_bus_of_track(
            [r.timestamp * 1e-6 for r in track],
            [r.T_global_from_ego for r in track],
            [r.ego_rotation_wxyz for r in track],
        )

    def __getitem__(self, index: int) -> dict[str, Any]:
        rec = self.reader[index]
        aug = self.augment
        rng = self._generator() if aug is not None else None
        T_cam = rec.T_camera_from_bev
        if aug is not None and (aug.extrinsic_noise_translation or aug.extrinsic_noise_rotation):
            T_cam = perturb_extrinsics(
                T_cam, rng, aug.extrinsic_noise_translation, aug.extrinsic_noise_rotation
            )
        images, lidar2img, sizes = [], [], []
        for i, path in enumerate(rec.image_paths):
            full = rec.image_sizes[i]
            size = self.network_size(full)
            from_source = (
                aug is not None
                and aug.source_resolution_prob > 0
                and rng.uniform() < aug.source_resolution_prob
            )
            if from_source:
                img = self._camera_source_image(path, full, size, rng)
            else:
                img = self.cache.load(path, size, full, self.resize_filter)
            if aug is not None and aug.camera_appearance:
                img = camera_appearance(img, rng, aug, jpeg=not from_source)
            h, w = img.shape[:2]
            sizes.append((h, w))
            lidar2img.append(lidar2img_matrix(rec.intrinsics[i], T_cam[i], full, (w, h)))
            if aug is not None and aug.photometric:
                img = photometric_distortion(img.astype(np.float32), rng)
            images.append(img)
        batch = normalized_batch(images, self.pad_divisor, self.pixel_mean, self.pixel_std)
        if self.fit_size is not None and batch.shape[-2:] != self.fit_size:
            # the whole network input, as the Predictor pads it, however wide the cameras
            full = np.zeros((*batch.shape[:2], *self.fit_size), dtype=np.float32)
            full[..., : batch.shape[-2], : batch.shape[-1]] = batch
            batch = full
        if aug is not None and aug.gridmask:
            batch = grid_mask(batch, rng, prob=aug.gridmask_prob)
        camera_mask = np.ones(len(images), dtype=bool)
        if aug is not None and aug.camera_dropout > 0:
            camera_mask = rng.uniform(size=len(images)) >= aug.camera_dropout
            if not camera_mask.any():
                camera_mask[rng.integers(len(images))] = True
            batch[~camera_mask] = 0.0
        elements = self.ground_truth(index)
        labels, pts, perm_mask = element_targets(
            elements, self.permutation_group, pc_range=self.pc_range
        )
        out = {
            "images": torch.from_numpy(batch),
            "lidar2img": torch.from_numpy(np.stack(lidar2img).astype(np.float32)),
            "camera_mask": torch.from_numpy(camera_mask),
            "can_bus": torch.from_numpy(self.can_bus(index).astype(np.float32)),
            "gt_labels": torch.from_numpy(labels),
            "gt_pts": torch.from_numpy(pts),
            "gt_perm_mask": torch.from_numpy(perm_mask),
            "gt_elements": list(elements),
            "sample_token": rec.sample_token,
        }
        if self.dense_targets is not None:
            dense = self._dense_targets(rec, elements, camera_mask, sizes, batch.shape[-2:])
            out.update({key: torch.from_numpy(value) for key, value in dense.items()})
        return out

    def _camera_source_image(
        self, path: Path, source_size: tuple[int, int], size: tuple[int, int], rng
    ) -> np.ndarray:
        """``augment.camera_source_image`` of an image file (decoded on every call, not
        cached; ``read_rgb`` raises ``DatasetFileError`` for an unreadable file)."""
        return camera_source_image(
            lambda r: read_rgb(path, r), source_size, size, rng, self.augment, self.resize_filter
        )

    def _dense_targets(
        self,
        rec: SampleRecord,
        elements: list[MapElement],
        camera_mask: np.ndarray,
        sizes: list[tuple[int, int]],
        padded: tuple[int, int],
    ) -> dict[str, np.ndarray]:
        """The sample's dense targets (module docstring), for images of ``sizes`` ``(h, w)``
        padded to ``padded``.

        They follow the images' true projections: extrinsic noise (``AugmentConfig``) changes
        the ``lidar2img`` the network is given, not what the pixels show, so the targets of
        the image features use the unperturbed calibration.
        """
        config = self.dense_targets
        if tuple(padded) != tuple(config.input_size):
            msg = (
                f"images pad to {tuple(padded)} but the dense targets are for input_size "
                f"{tuple(config.input_size)}: give the dataset the network's image size"
            )
            raise ValueError(msg)
        true_lidar2img = np.stack(
            [
                lidar2img_matrix(k, t, full, (w, h))
                for k, t, full, (h, w) in zip(
                    rec.intrinsics, rec.T_camera_from_bev, rec.image_sizes, sizes, strict=True
                )
            ]
        )
        points = self.reader.lidar_points(rec) if config.depth else None
        return sample_targets(
            config,
            elements,
            true_lidar2img,
            camera_mask,
            sizes,
            rec.T_global_from_bev,
            points,
            self.pc_range,
        )


class JoinedDataset(ConcatDataset):
    """Several ``MapDataset`` one after the other, as one training set.

    Like ``ConcatDataset``, and also has ``reseed`` (the trainer's per-sample augmentation
    seed), which it hands to every joined dataset: the next index then draws from a freshly
    seeded generator, whichever dataset it falls in.
    """

    def reseed(self, seed: int) -> None:
        """Seed every joined dataset's augmentation generator (see ``MapDataset.reseed``)."""
        for dataset in self.datasets:
            dataset.reseed(seed)


#: Sample keys of equal shape in every sample, stacked by ``collate``; the dense targets only
#: where the samples have them.
STACKED_KEYS: tuple[str, ...] = ("images", "lidar2img", "camera_mask", "can_bus")
DENSE_TARGET_KEYS: tuple[str, ...] = ("gt_bev_seg", "gt_pv_seg", "gt_depth")


def collate(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Batch samples: images ``(B, N_cam, 3, H, W)``, lidar2img ``(B, N_cam, 4, 4)``,
    camera_mask ``(B, N_cam)``, can_bus ``(B, 18)`` stacked, and the dense targets where the
    samples carry them: gt_bev_seg ``(B, C, bev_h, bev_w)``, gt_pv_seg ``(B, N_cam, C, Hf,
    Wf)``, gt_depth ``(B, N_cam, Hf, Wf)``; gt_labels, gt_pts, gt_perm_mask, gt_elements and
    sample_token as lists of length B.
    """
    dense = [key for key in DENSE_TARGET_KEYS if key in samples[0]]
    out: dict[str, Any] = {
        key: torch.stack([s[key] for s in samples]) for key in (*STACKED_KEYS, *dense)
    }
    for key in ("gt_labels", "gt_pts", "gt_perm_mask", "gt_elements", "sample_token"):
        out[key] = [s[key] for s in samples]
    return out
