"""``fit``: a whole training run (set-up, resume, epochs, validation, checkpoints, logs).

Exact resume: the data order is a function of (seed, epoch) (``ResumableBatchSampler``),
every sample's augmentation randomness a function of (seed, epoch, index)
(``SeededDataset``; a dataset that keeps its own generator must offer ``reseed(seed)`` for
this, else resumed augmentations differ), the schedule a function of the step, and
checkpoints hold the model, optimiser, loss scaler, the position in the epoch and every
rank's random generator states (dropout). A run interrupted by SIGINT or SIGTERM saves
``last.pt`` at the next step boundary; ``--resume`` continues from there as if never
stopped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import random
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from maptr_ros.camera.bev_frame import LIDAR_TOP_BEV
from maptr_ros.camera.nuscenes_rig import SensorCalibration
from maptr_ros.camera.rig_calibration import RigCalibration, load_rig
from maptr_ros.checkpoint import CheckpointError, load_checkpoint, model_payload, save_checkpoint
from maptr_ros.data import dataset as map_dataset
from maptr_ros.data.augment import CAMERA_ROBUST
from maptr_ros.data.dense_targets import DenseTargetConfig
from maptr_ros.model import MapTRConfig, build_model, get_config
from maptr_ros.model.from_checkpoint import camera_weights, checkpoint_config, load_weights
from maptr_ros.model.losses import SetCriterion, build_criterion
from maptr_ros.model.maptr import DENSE_HEADS_PREFIX
from maptr_ros.runtime.device_policy import resolve_device
from maptr_ros.training.config import TrainConfig, TrainConfigError
from maptr_ros.training.distributed import (
    DistInfo,
    all_gather_objects,
    all_reduce_sum,
    barrier,
    cleanup_distributed,
    init_distributed,
    local_rank_from_env,
)
from maptr_ros.training.engine import (
    AmpSettings,
    StepSettings,
    TrainState,
    evaluate_map,
    predict_loader,
    resolve_amp,
    train_one_epoch,
)
from maptr_ros.training.metrics import MetricsLog, plot_loss_curve
from maptr_ros.training.optim import build_optimizer
from maptr_ros.training.rng_state import capture_rng_state, restore_rng_state
from maptr_ros.training.sampler import ResumableBatchSampler

LAST = "last.pt"
BEST = "best.pt"


class SeededDataset(Dataset):
    """Runs every ``dataset[index]`` under generators seeded by (seed, epoch, index).

    Random augmentation then no longer depends on worker count, worker assignment or where
    a resumed epoch starts; the caller's generator states are restored afterwards. A dataset
    with its own generator exposes ``reseed(seed)``, which is called with the sample's seed.
    """

    def __init__(self, dataset: Dataset, seed: int) -> None:
        self.dataset = dataset
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, index: int) -> Any:
        sample_seed = (self.seed * 1_000_003 + self.epoch * 10_007 + index) % (2**31)
        saved = capture_rng_state()
        try:
            torch.manual_seed(sample_seed)
            np.random.seed(sample_seed)
            random.seed(sample_seed)
            if hasattr(self.dataset, "reseed"):
                self.dataset.reseed(sample_seed)
            return self.dataset[index]
        finally:
            restore_rng_state(saved)


class _StopFlag:
    """Set by SIGINT/SIGTERM; checked at step boundaries (a second SIGINT aborts).

    Also notes SIGCONT (``continued``): the process was stopped (SIGSTOP, Ctrl-Z) and has
    gone on, so the step in progress must not count the stopped time as training.
    """

    def __init__(self) -> None:
        self.requested = False
        self.continued = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopFlag:
        handlers = {signal.SIGINT: self._handle_stop, signal.SIGTERM: self._handle_stop}
        if hasattr(signal, "SIGCONT"):  # POSIX only
            handlers[signal.SIGCONT] = self._handle_continue
        for sig, handler in handlers.items():
            with contextlib.suppress(ValueError):  # not the main thread
                self._previous[sig] = signal.signal(sig, handler)
        return self

    def take_continued(self) -> bool:
        """Whether a SIGCONT came since the last call."""
        continued, self.continued = self.continued, False
        return continued

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle_continue(self, signum: int, frame: object) -> None:
        self.continued = True

    def _handle_stop(self, signum: int, frame: object) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True
        print("\nstop requested: saving at the end of this step", file=sys.stderr)


class _StepClock:
    """Wall-clock seconds of each training step, ``restart`` marking where a step begins.

    A step during which the process was stopped counts at the previous step's time.
    """

    def __init__(self) -> None:
        self.started = time.perf_counter()
        self.last_step_s: float | None = None

    def restart(self, now: float | None = None) -> None:
        """Start timing from ``now`` (what came before is not training)."""
        self.started = time.perf_counter() if now is None else now

    def lap(self, was_stopped: bool, now: float | None = None) -> float:
        """Seconds of the step that ends ``now``; the next one starts there."""
        now = time.perf_counter() if now is None else now
        step_s = now - self.started
        if was_stopped and self.last_step_s is not None:
            step_s = min(step_s, self.last_step_s)
        self.last_step_s = step_s
        self.started = now
        return step_s


def build_datasets(cfg: TrainConfig, model_config: MapTRConfig) -> tuple[Dataset, Dataset | None]:
    """The training (augmented) and validation ``MapDataset`` of a run.

    The training set joins ``cfg.dataroot``'s training split with those of
    ``cfg.extra_train_dataroots``, in that order; validation is ``cfg.dataroot``'s alone.
    """
    dense = None
    if model_config.has_dense_heads:
        dense = DenseTargetConfig.for_network(
            model_config,
            bev_seg=model_config.aux_bev_seg,
            pv_seg=model_config.aux_pv_seg,
            depth=model_config.aux_depth,
        )

    robust = CAMERA_ROBUST if cfg.camera_robust else None  # None: the defaults when training

    def make(root: str, split: str, train: bool) -> Dataset:
        # Each camera's images are fitted into the network input, as the Predictor fits them.
        return map_dataset.MapDataset.for_network(
            root,
            cfg.version,
            split,
            model_config,
            permutation_group=cfg.permutation_group,
            train=train,
            augment=robust if train else None,
            dense_targets=dense if train else None,
        )

    train_set = make(cfg.dataroot, cfg.train_split, cfg.augment)
    if cfg.extra_train_dataroots:
        extra = [make(root, cfg.train_split, cfg.augment) for root in cfg.extra_train_dataroots]
        train_set = map_dataset.JoinedDataset([train_set, *extra])
    val_set = make(cfg.dataroot, cfg.val_split, False) if cfg.val_split else None
    return train_set, val_set


def resolve_model_config(
    cfg: TrainConfig, model_config: MapTRConfig | None, ckpt: dict[str, Any] | None
) -> MapTRConfig:
    if ckpt is not None:
        return checkpoint_config(ckpt, Path(cfg.out) / LAST, cfg.model)
    mcfg = model_config if model_config is not None else get_config(cfg.model)
    rig = run_rig(cfg)
    if rig is not None:
        mcfg = mcfg.for_rig(rig.camera_names)
    if cfg.dropout is not None:
        mcfg = mcfg.replace(dropout=cfg.dropout)
    if cfg.freeze_backbone_bn is not None:
        mcfg = mcfg.replace(freeze_backbone_bn=cfg.freeze_backbone_bn)
    dense = cfg.dense_weights
    return mcfg.replace(
        num_one2many=cfg.one2many,
        dec_self_attn="decoupled" if cfg.decoupled_attn else mcfg.dec_self_attn,
        aux_bev_seg="loss_bev_seg" in dense,
        aux_pv_seg="loss_pv_seg" in dense,
        aux_depth="loss_depth" in dense,
    )


def run_rig(cfg: TrainConfig) -> RigCalibration | None:
    """The run's rig (``--rig``), None for the nuScenes rig; CalibrationError if bad."""
    return load_rig(cfg.rig) if cfg.rig else None


def run_bev_frame(cfg: TrainConfig) -> SensorCalibration:
    """The BEV frame the run's checkpoints record: the rig's, else nuScenes' LIDAR_TOP."""
    rig = run_rig(cfg)
    return LIDAR_TOP_BEV if rig is None else rig.bev


def _loader(
    dataset: Dataset, sampler: ResumableBatchSampler, cfg: TrainConfig, collate: Callable
) -> DataLoader:
    return DataLoader(
        dataset,
        batch_sampler=sampler,
        num_workers=cfg.num_workers,
        collate_fn=collate,
        pin_memory=torch.cuda.is_available(),
        generator=torch.Generator().manual_seed(cfg.seed + sampler.epoch),
    )


def fit(
    cfg: TrainConfig,
    resume: bool = False,
    train_set: Dataset | None = None,
    val_set: Dataset | None = None,
    model_config: MapTRConfig | None = None,
    collate: Callable[[list[dict]], dict] | None = None,
) -> Path:
    """Train (or resume) a run; returns the run directory.

    Args:
        cfg: the training settings.
        resume: continue from ``<cfg.out>/last.pt``.
        train_set, val_set: datasets following the dataset contract; by default the
            ``MapDataset`` splits of ``cfg`` (``val_set`` None disables validation then).
        model_config: the network config; by default ``get_config(cfg.model)``.
        collate: the batch collate function; by default ``maptr_ros.data.dataset.collate``.
    """
    device = resolve_device(cfg.device, local_rank_from_env())
    info = init_distributed(device)
    try:
        return _fit(_set_up(cfg, resume, train_set, val_set, model_config, collate, device, info))
    finally:
        cleanup_distributed()


@dataclasses.dataclass
class _Run:
    """The parts of a training run that its epochs, steps, validation and saving share."""

    cfg: TrainConfig
    mcfg: MapTRConfig
    info: DistInfo
    run_dir: Path
    #: The bare network (saved and validated); ``ddp_model`` is what trains: the same
    #: network, wrapped in ``DistributedDataParallel`` when distributed.
    model: torch.nn.Module
    ddp_model: torch.nn.Module
    criterion: SetCriterion
    optimizer: torch.optim.Optimizer
    scaler: torch.amp.GradScaler | None
    state: TrainState
    train_set: SeededDataset
    sampler: ResumableBatchSampler
    val_set: Dataset | None
    collate: Callable[[list[dict]], dict]
    settings: StepSettings
    log: MetricsLog
    num_epochs: int

    def save(self, path_name: str, rng_states: list[dict[str, Any]]) -> None:
        """Write a checkpoint ``<run_dir>/<path_name>`` (main process only)."""
        if not self.info.is_main:
            return
        rig = run_rig(self.cfg)
        payload = model_payload(self.model, self.mcfg, run_bev_frame(self.cfg), rig)
        payload.update(
            train_config=self.cfg.to_dict(),
            optimizer=self.optimizer.state_dict(),
            scaler=self.scaler.state_dict() if self.scaler is not None else None,
            state=dataclasses.asdict(self.state),
            rng=rng_states,
        )
        save_checkpoint(self.run_dir / path_name, payload)


def _fit(run: _Run) -> Path:
    """Train the set-up run to its end (or until stopped); returns the run directory."""
    with _StopFlag() as stop_flag:
        _train_epochs(run, _AfterStep(run, stop_flag))
    if run.info.is_main:
        plot_loss_curve(run.run_dir)
    barrier()
    return run.run_dir


def _set_up(
    cfg: TrainConfig,
    resume: bool,
    train_set: Dataset | None,
    val_set: Dataset | None,
    model_config: MapTRConfig | None,
    collate: Callable[[list[dict]], dict] | None,
    device: torch.device,
    info: DistInfo,
) -> _Run:
    """Build (or resume) every part of a run, the metrics log opened on every rank."""
    run_dir = Path(cfg.out)
    ckpt = load_checkpoint(run_dir / LAST) if resume else None
    mcfg = resolve_model_config(cfg, model_config, ckpt)
    if train_set is None:
        train_set, val_set = build_datasets(cfg, mcfg)
    amp = resolve_amp(cfg.precision, device)
    model = _build_network(cfg, mcfg, info, device)
    criterion = _build_run_criterion(cfg, mcfg)
    optimizer = build_optimizer(model, cfg.base_lr, cfg.weight_decay, cfg.backbone_lr_mult)
    scaler = torch.amp.GradScaler(device.type) if amp.use_scaler else None
    seeded_train = SeededDataset(train_set, cfg.seed)
    sampler = ResumableBatchSampler(
        len(seeded_train), cfg.batch_size, info.rank, info.world_size, cfg.seed
    )
    total_steps, num_epochs = _schedule_length(cfg, sampler, len(seeded_train), info.world_size)
    state = _start_state(cfg, mcfg, info, ckpt, model, optimizer, scaler)
    ddp_model: torch.nn.Module = model
    if info.distributed:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    log = _open_log(run_dir, cfg, mcfg, info, state, fresh=ckpt is None)
    return _Run(
        cfg=cfg,
        mcfg=mcfg,
        info=info,
        run_dir=run_dir,
        model=model,
        ddp_model=ddp_model,
        criterion=criterion,
        optimizer=optimizer,
        scaler=scaler,
        state=state,
        train_set=seeded_train,
        sampler=sampler,
        val_set=val_set,
        collate=collate or map_dataset.collate,
        settings=_step_settings(cfg, total_steps, amp, device, info),
        log=log,
        num_epochs=num_epochs,
    )


def _step_settings(
    cfg: TrainConfig, total_steps: int, amp: AmpSettings, device: torch.device, info: DistInfo
) -> StepSettings:
    """What every training step of the run needs besides the model and the data."""
    return StepSettings(
        base_lr=cfg.base_lr,
        total_steps=total_steps,
        warmup_steps=cfg.warmup_steps,
        warmup_ratio=cfg.warmup_ratio,
        min_lr_ratio=cfg.min_lr_ratio,
        grad_clip=cfg.grad_clip,
        accum=cfg.accum,
        amp=amp,
        device=device,
        distributed=info.distributed,
        show_progress=info.is_main,
    )


def _build_network(
    cfg: TrainConfig, mcfg: MapTRConfig, info: DistInfo, device: torch.device
) -> torch.nn.Module:
    """The network on ``device``, its initial weights identical on every rank."""
    torch.manual_seed(cfg.seed)
    model = build_model(mcfg)
    sync_bn = cfg.sync_bn and not mcfg.freeze_backbone_bn
    if info.distributed and device.type == "cuda" and sync_bn:
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return model.to(device)


def _build_run_criterion(cfg: TrainConfig, mcfg: MapTRConfig) -> SetCriterion:
    """The criterion with the run's loss weights (one-to-many only if the network has it)."""
    return build_criterion(
        mcfg.num_classes,
        mcfg.pc_range,
        cfg.cls_weight,
        cfg.pts_weight,
        cfg.dir_weight,
        one2many_weight=cfg.one2many_weight if mcfg.num_one2many else 0.0,
        one2many_k=cfg.one2many_k,
        dense_weights=cfg.dense_weights,
    )


def _schedule_length(
    cfg: TrainConfig, sampler: ResumableBatchSampler, num_samples: int, world_size: int
) -> tuple[int, int]:
    """``(total_steps, num_epochs)`` of the run; TrainConfigError if not even one step fits."""
    steps_per_epoch = sampler.num_batches() // cfg.accum
    if steps_per_epoch < 1:
        msg = (
            f"{num_samples} training samples cannot fill one step of "
            f"{cfg.batch_size} x {cfg.accum} x {world_size} processes"
        )
        raise TrainConfigError(msg)
    # ``max_steps`` sets the schedule's length in steps (for budgets measured in steps or
    # time); the epochs are then as many as those steps need, the last one cut short.
    total_steps = cfg.max_steps or steps_per_epoch * cfg.epochs
    return total_steps, math.ceil(total_steps / steps_per_epoch)


def _start_state(
    cfg: TrainConfig,
    mcfg: MapTRConfig,
    info: DistInfo,
    ckpt: dict[str, Any] | None,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler | None,
) -> TrainState:
    """The run's progress at its start: fresh (weights from ``--init-weights`` if given) or
    ``ckpt``'s, with the model, optimiser, scaler and this rank's dropout stream restored."""
    if ckpt is None:
        if cfg.init_weights:
            _load_initial_weights(model, mcfg, cfg.init_weights)
        torch.manual_seed(cfg.seed + 1 + info.rank)  # dropout stream of this rank
        return TrainState()
    load_weights(model, ckpt, Path(cfg.out) / LAST)
    optimizer.load_state_dict(ckpt["optimizer"])
    if scaler is not None and ckpt.get("scaler"):
        scaler.load_state_dict(ckpt["scaler"])
    state = TrainState(**ckpt["state"])
    rng = ckpt.get("rng", [])
    if len(rng) == info.world_size:
        restore_rng_state(rng[info.rank])
    else:
        torch.manual_seed(cfg.seed + 1 + info.rank + state.step)
    return state


def _open_log(
    run_dir: Path,
    cfg: TrainConfig,
    mcfg: MapTRConfig,
    info: DistInfo,
    state: TrainState,
    fresh: bool,
) -> MetricsLog:
    """The run's metrics log, cut back to ``state.step`` (emptied on a ``fresh`` run) and
    given the run's configs; all ranks wait until the main one has done so."""
    log = MetricsLog(run_dir)
    if info.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        if fresh and log.path.exists():
            log.path.unlink()
        log.truncate_after(state.step)
        log.write("config", step=state.step, train=cfg.to_dict(), model=dataclasses.asdict(mcfg))
    barrier()
    return log


class _AfterStep:
    """``train_one_epoch``'s ``after_step`` hook: counts the step's training time, logs the
    window's mean metrics every ``log_every`` steps, and saves ``last.pt`` periodically and
    when the run stops (a signal, ``stop_after`` or the schedule's end on any rank)."""

    def __init__(self, run: _Run, stop_flag: _StopFlag) -> None:
        self.run = run
        self.stop_flag = stop_flag
        self.clock = _StepClock()  # for state.train_seconds
        self.window: dict[str, list[float]] = {}
        self.window_start = run.state.train_seconds

    def __call__(self, metrics: dict[str, float]) -> bool:
        """Handle the step just taken; whether the run stops now."""
        run, state = self.run, self.run.state
        state.train_seconds += self.clock.lap(self.stop_flag.take_continued())
        for key, value in metrics.items():
            self.window.setdefault(key, []).append(value)
        if state.step % run.cfg.log_every == 0:
            self._log_window(metrics["lr"])
        stop = self._any_rank_stops()
        periodic = run.cfg.ckpt_every > 0 and state.step % run.cfg.ckpt_every == 0
        if stop or periodic:
            run.save(LAST, all_gather_objects(capture_rng_state()))
        self.clock.restart()  # saving is not training
        return stop

    def _log_window(self, lr: float) -> None:
        """One ``train`` record of the window's means over steps and ranks; a new window."""
        run, state = self.run, self.run.state
        keys = sorted(self.window)
        means = torch.tensor(
            [float(np.mean(self.window[k])) for k in keys], device=run.settings.device
        )
        means = all_reduce_sum(means) / run.info.world_size
        if run.info.is_main:
            record = dict(zip(keys, means.tolist(), strict=True))
            record["lr"] = lr
            window_s = state.train_seconds - self.window_start
            record["sec_per_step"] = window_s / len(self.window["loss"])
            record["train_hours"] = state.train_seconds / 3600.0
            run.log.write("train", step=state.step, epoch=state.epoch, **record)
        self.window.clear()
        self.window_start = state.train_seconds

    def _any_rank_stops(self) -> bool:
        """Whether some rank was asked to stop or has reached ``stop_after`` or the end."""
        run, state = self.run, self.run.state
        want_stop = (
            self.stop_flag.requested
            or (run.cfg.stop_after is not None and state.step >= run.cfg.stop_after)
            or state.step >= run.settings.total_steps
        )
        flag = all_reduce_sum(torch.tensor(float(want_stop), device=run.settings.device))
        return flag.item() > 0


def _train_epochs(run: _Run, after_step: _AfterStep) -> None:
    """Train epoch after epoch until the schedule ends or ``after_step`` stops the run."""
    state = run.state
    total_steps = run.settings.total_steps
    stopped = False
    while state.epoch < run.num_epochs and state.step < total_steps and not stopped:
        run.train_set.epoch = state.epoch
        run.sampler.set_epoch(state.epoch, state.batch_in_epoch)
        loader = _loader(run.train_set, run.sampler, run.cfg, run.collate)
        after_step.clock.restart()  # validation and saving before this are not training
        stopped = train_one_epoch(
            run.ddp_model,
            run.criterion,
            loader,
            run.optimizer,
            run.scaler,
            state,
            run.settings,
            after_step,
        )
        finished = state.step >= total_steps
        if stopped and not finished:
            break
        _end_epoch(run, finished)


def _end_epoch(run: _Run, finished: bool) -> None:
    """Close an epoch: validate when due, save ``last.pt`` (and every ``keep_every``-th
    epoch's checkpoint), redraw the loss curve."""
    state, cfg = run.state, run.cfg
    state.epoch += 1
    state.batch_in_epoch = 0
    if run.val_set is not None and (
        state.epoch % cfg.val_every == 0 or state.epoch == run.num_epochs or finished
    ):
        _validate(run, run.val_set)
    rng_states = all_gather_objects(capture_rng_state())
    run.save(LAST, rng_states)
    if cfg.keep_every > 0 and state.epoch % cfg.keep_every == 0:
        run.save(f"epoch_{state.epoch:03d}.pt", rng_states)
    if run.info.is_main:
        plot_loss_curve(run.run_dir)


def _validate(run: _Run, val_set: Dataset) -> None:
    """Validation mAP of the run's network, logged; ``best.pt`` saved when it is the best."""
    cfg, info, state = run.cfg, run.info, run.state
    sampler = ResumableBatchSampler(
        len(val_set), cfg.batch_size, info.rank, info.world_size, shuffle=False, drop_last=False
    )
    loader = DataLoader(
        val_set, batch_sampler=sampler, num_workers=cfg.num_workers, collate_fn=run.collate
    )
    settings = run.settings
    preds, gts = predict_loader(
        run.model, loader, settings.device, settings.amp, run.mcfg.pc_range, info.is_main
    )
    if not info.is_main:
        return
    m_ap, per_class = evaluate_map(preds, gts)
    run.log.write(
        "val",
        step=state.step,
        epoch=state.epoch,
        train_hours=state.train_seconds / 3600.0,
        mAP=m_ap,
        **per_class,
    )
    print(f"epoch {state.epoch}: val mAP {m_ap:.2f}", file=sys.stderr)
    if state.best_map is None or m_ap > state.best_map:
        state.best_map = m_ap
        run.save(BEST, [])


def _load_initial_weights(model: torch.nn.Module, mcfg: MapTRConfig, path: str) -> None:
    """Copy the weights of a checkpoint whose network config equals ``mcfg`` (except its name,
    dropout and cameras) into ``model``; CheckpointError otherwise. The per-camera weights
    of cameras the checkpoint lacks keep their fresh initialisation, said on stderr."""
    init = load_checkpoint(path)
    theirs = checkpoint_config(init, path)
    ignored = {
        "name": mcfg.name,
        "dropout": mcfg.dropout,
        "attn_dropout": mcfg.attn_dropout,
        "camera_names": mcfg.camera_names,
    }
    if theirs.replace(**ignored).for_inference() != mcfg.for_inference():
        msg = f"--init-weights {path}: its network config differs from {mcfg.name!r}"
        raise CheckpointError(msg)
    # The training-only parts (one-to-many queries, dense heads) may differ: what exists
    # in both is copied, the rest keeps its initialisation. A released model keeps them
    # apart, under ``training_weights``.
    own = model.state_dict()
    weights = {}
    for key, stored in {**init["model"], **init.get("training_weights", {})}.items():
        if key not in own:
            continue
        if key == "decoder.instance_embedding.weight" and stored.shape != own[key].shape:
            rows = min(stored.shape[0], own[key].shape[0])
            weights[key] = torch.cat([stored[:rows].to(own[key]), own[key][rows:]])
        else:
            weights[key] = stored
    per_camera, report = camera_weights(
        init["model"], own, tuple(theirs.camera_names), tuple(mcfg.camera_names)
    )
    weights.update(per_camera)
    for line in report:
        print(f"maptr-train: --init-weights {path}: {line}", file=sys.stderr)
    missing = [k for k in own if k not in weights and not k.startswith(DENSE_HEADS_PREFIX)]
    if missing:
        msg = f"--init-weights {path}: lacks {', '.join(missing[:5])}"
        raise CheckpointError(msg)
    model.load_state_dict(weights, strict=False)
