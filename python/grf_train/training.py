"""The training loop shared by both stages: Adam(W), fixed or adaptive batch size, early stopping.

The adaptive schedule is the paper's Algorithm 1 (after ADABATCH): start at batch 16 with a
loss checkpoint of 0.1 N^2; after an epoch whose training MSE (in N^2) is below the
checkpoint, the checkpoint is multiplied by 0.75 and the batch size doubled.

Each epoch ends with an atomic checkpoint (temporary file, then rename), so an interrupt
(Ctrl-C) leaves the last complete epoch usable.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from grf_train.atomic import write_text
from grf_train.models import MLP


@dataclass
class TrainConfig:
    """Optimiser and schedule settings (losses in N^2, learning rates per step)."""

    epochs: int = 300
    lr: float = 1e-3
    weight_decay: float = 0.0
    batch: int = 16
    adaptive: bool = True
    checkpoint: float = 0.1
    checkpoint_factor: float = 0.75
    batch_factor: int = 2
    max_batch: int = 65536
    schedule: str = "constant"  # constant | onecycle | cosine
    patience: int = 0  # epochs without validation improvement before stopping; 0 = never
    target_rmse: float = 0.0  # stop once validation RMSE (N) is below this; 0 = never
    max_seconds: float = 0.0  # wall-time budget; 0 = none
    seed: int = 0

    def check(self) -> TrainConfig:
        """Raise ValueError naming the first setting out of its range; return the config."""
        finite = math.isfinite
        for ok, what in (
            (self.epochs >= 1, f"epochs {self.epochs}: at least 1"),
            (self.batch >= 1, f"batch {self.batch}: at least 1"),
            (finite(self.lr) and self.lr > 0, f"learning rate {self.lr}: positive"),
            (finite(self.weight_decay) and self.weight_decay >= 0,
             f"weight decay {self.weight_decay}: zero or positive"),
            (finite(self.checkpoint) and self.checkpoint > 0,
             f"checkpoint loss {self.checkpoint}: positive"),
            (0 < self.checkpoint_factor < 1, f"checkpoint factor {self.checkpoint_factor}: in (0, 1)"),
            (self.batch_factor >= 1, f"batch factor {self.batch_factor}: at least 1"),
            (self.patience >= 0, f"patience {self.patience}: zero or positive"),
            (finite(self.target_rmse) and self.target_rmse >= 0,
             f"target RMSE {self.target_rmse} N: zero or positive"),
            (finite(self.max_seconds) and self.max_seconds >= 0,
             f"time budget {self.max_seconds} s: zero or positive"),
        ):
            if not ok:
                raise ValueError(f"training: {what}")
        return self

    def to_dict(self) -> dict:
        """Plain dict for metrics files."""
        return asdict(self)


def anneal_by_time(opt: torch.optim.Optimizer, cfg: TrainConfig, epochs_done: int,
                   elapsed: float) -> None:
    """Cosine decay over whichever budget runs out first: when the wall-time budget is used up
    faster than the epochs (a slow or loaded machine), set the rate from the time fraction, so
    a run the budget stops still ends annealed rather than at a high rate. Never raises it."""
    by_time = elapsed / cfg.max_seconds
    if by_time <= epochs_done / cfg.epochs:
        return
    lr = cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, by_time)))
    for g in opt.param_groups:
        g["lr"] = min(g["lr"], lr)


@dataclass
class History:
    """Per-epoch record of a training run (MSE in N^2, time in s)."""

    epochs: list[dict] = field(default_factory=list)
    best_epoch: int = -1
    best_val_mse: float = math.inf
    seconds: float = 0.0
    seconds_to_target: float | None = None
    stopped: str = "epochs"

    def to_dict(self) -> dict:
        """Plain dict for metrics files."""
        return asdict(self)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write text to a temporary file in the same directory, then rename over ``path``."""
    write_text(path, text)


def predict(model: MLP, x: torch.Tensor, batch: int = 65536) -> np.ndarray:
    """Model output in N for physical inputs, as float64 numpy."""
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            out.append(model(x[i:i + batch]).double().numpy())
    return np.concatenate(out) if out else np.empty(0)


def make_optimiser(model: MLP, cfg: TrainConfig) -> torch.optim.Optimizer:
    """Adam, or AdamW with ``cfg.weight_decay > 0``, at ``cfg.lr``."""
    params = list(model.parameters())
    if cfg.weight_decay > 0:
        return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.Adam(params, lr=cfg.lr)


def make_scheduler(opt: torch.optim.Optimizer, cfg: TrainConfig, steps_per_epoch: int
                   ) -> torch.optim.lr_scheduler.LRScheduler | None:
    """The learning-rate schedule of ``cfg.schedule`` (None: constant). ``onecycle`` steps per
    batch, ``cosine`` per epoch."""
    if cfg.schedule == "onecycle":
        if cfg.adaptive:
            raise ValueError("the onecycle schedule needs a fixed batch size")
        return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr,
                                                   total_steps=cfg.epochs * steps_per_epoch)
    if cfg.schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    if cfg.schedule != "constant":
        raise ValueError(f"unknown schedule {cfg.schedule!r}: constant | onecycle | cosine")
    return None


@dataclass
class _Run:
    """What a run carries from epoch to epoch (and a checkpoint resumes)."""

    best_state: dict
    hist: History
    batch: int
    checkpoint: float
    start_epoch: int = 0


def _resume(resume: dict, model: MLP, opt: torch.optim.Optimizer,
            sched: torch.optim.lr_scheduler.LRScheduler | None, gen: torch.Generator,
            checkpoint_path: str | Path | None) -> _Run:
    """Restore a run from the resume part of a checkpoint written by :func:`fit`."""
    try:
        model.load_state_dict(resume["model"])
        opt.load_state_dict(resume["optimizer"])
        if sched is not None and resume.get("scheduler") is not None:
            sched.load_state_dict(resume["scheduler"])
        gen.set_state(resume["rng"])
        return _Run(resume["best_state"], History(**resume["history"]), resume["batch"],
                    resume["checkpoint"], resume["epoch"] + 1)
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        lines = str(exc).strip().splitlines()
        why = lines[-1].strip() if lines else type(exc).__name__
        raise ValueError(f"{checkpoint_path or 'the checkpoint'}: cannot resume this run from "
                         f"it ({why}); resume with the network, schedule and batch it was "
                         "trained with") from exc


def train_epoch(model: MLP, opt: torch.optim.Optimizer,
                sched: torch.optim.lr_scheduler.LRScheduler | None, cfg: TrainConfig,
                x: torch.Tensor, y: torch.Tensor, w: torch.Tensor | None, perm: torch.Tensor,
                batch: int) -> float:
    """One pass over the rows in the order ``perm``; returns the mean (weighted) loss on the
    normalised output."""
    model.train()
    total, count = 0.0, 0
    xn_all = (x - model.in_mean) / model.in_std
    yn_all = (y - model.out_mean) / model.out_std
    for i in range(0, len(x), batch):
        idx = perm[i:i + batch]
        sq = (model.forward_normalised(xn_all[idx]) - yn_all[idx]).pow(2)
        loss = sq.mean() if w is None else (w[idx] * sq).sum() / w[idx].sum().clamp_min(1e-12)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if sched is not None and cfg.schedule == "onecycle":
            sched.step()
        total += float(loss.item()) * len(idx)
        count += len(idx)
    return total / count


def _stop_reason(cfg: TrainConfig, hist: History, epoch: int, elapsed: float) -> str | None:
    """Why training stops after ``epoch`` (``target``, ``patience``, ``time``), or None."""
    if cfg.target_rmse > 0 and math.sqrt(hist.best_val_mse) < cfg.target_rmse \
            and hist.seconds_to_target is None:
        hist.seconds_to_target = elapsed
        return "target"
    if cfg.patience > 0 and epoch - hist.best_epoch >= cfg.patience:
        return "patience"
    if cfg.max_seconds > 0 and elapsed > cfg.max_seconds:
        return "time"
    return None


def fit(model: MLP, x_train: torch.Tensor, y_train: torch.Tensor,
        x_val: torch.Tensor | None, y_val: torch.Tensor | None, cfg: TrainConfig,
        checkpoint_path: str | Path | None = None, progress: bool = True,
        desc: str = "train", on_epoch: Callable[[int, MLP], None] | None = None,
        resume: dict | None = None, stage: str = "stage1",
        features: dict | None = None, prior: dict | None = None,
        w_train: torch.Tensor | None = None, output_min: float | None = None,
        on_record: Callable[[dict], None] | None = None) -> History:
    """Train ``model`` in place; on return it holds the best-validation weights.

    Normalisation must be set on the model beforehand. The loss is the MSE of the normalised
    output; with ``w_train`` (one non-negative weight per training row) each batch's loss is the
    weighted mean of the squared errors (and so is the reported ``train_mse``). Without
    validation data the last epoch is kept. Each epoch writes the checkpoint to
    ``checkpoint_path`` (:func:`grf_train.weights.save_training_checkpoint`, ``grf-ckpt/1``):
    ``stage`` holds the best weights so far, so ``grf-train export --checkpoint`` can use it
    after an interrupt; the rest resumes training (``resume``). With a stage-1 ``prior`` spec
    (``grf_train.prior``), ``y_*`` are the residuals the network learns and the checkpoint
    records the spec, so the exported model adds the prior back; ``output_min`` (N) is recorded
    likewise as the stage's output floor (training ignores it). ``on_record`` receives each
    epoch's record (the entry of ``History.epochs``) as it is made: a live learning curve.
    """
    cfg.check()
    n = len(x_train)
    if n == 0:
        raise ValueError("no training rows")
    if w_train is not None and (len(w_train) != n or bool((w_train < 0).any())
                                or not bool(torch.isfinite(w_train).all())):
        raise ValueError("w_train needs one finite, non-negative weight per training row")
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    opt = make_optimiser(model, cfg)
    batch = min(cfg.batch, n)
    sched = make_scheduler(opt, cfg, math.ceil(n / batch))
    out_var = float(model.out_std.item()) ** 2
    run = (_Run(copy.deepcopy(model.state_dict()), History(), batch, cfg.checkpoint)
           if resume is None else _resume(resume, model, opt, sched, gen, checkpoint_path))
    hist = run.hist
    t0 = time.perf_counter() - hist.seconds
    bar = tqdm(range(run.start_epoch, cfg.epochs), desc=desc, disable=not progress, leave=False,
               unit="epoch")
    for epoch in bar:
        perm = torch.randperm(n, generator=gen)
        train_mse = train_epoch(model, opt, sched, cfg, x_train, y_train, w_train, perm,
                                run.batch) * out_var
        if sched is not None and cfg.schedule == "cosine":
            sched.step()
            if cfg.max_seconds > 0:
                anneal_by_time(opt, cfg, epoch + 1, time.perf_counter() - t0)
        rec = {"epoch": epoch, "batch": run.batch, "train_mse": train_mse,
               "lr": opt.param_groups[0]["lr"]}
        if x_val is not None and y_val is not None and len(x_val):
            rec["val_mse"] = float(np.mean((predict(model, x_val) - y_val.double().numpy()) ** 2))
        score = rec.get("val_mse", train_mse)
        if score < hist.best_val_mse or "val_mse" not in rec:
            hist.best_val_mse, hist.best_epoch = score, epoch
            run.best_state = copy.deepcopy(model.state_dict())
        rec["seconds"] = hist.seconds = time.perf_counter() - t0
        hist.epochs.append(rec)
        bar.set_postfix(batch=run.batch, train=f"{train_mse:.3g}",
                        val=f"{rec.get('val_mse', float('nan')):.3g}")
        if cfg.adaptive and train_mse < run.checkpoint:  # the paper's adaptive batch size
            run.checkpoint *= cfg.checkpoint_factor
            run.batch = min(run.batch * cfg.batch_factor, cfg.max_batch, n)
        if checkpoint_path is not None:
            _save(checkpoint_path, model, opt, sched, gen, cfg, run, epoch, stage, features,
                  prior, output_min)
        if on_epoch is not None:
            on_epoch(epoch, model)
        if on_record is not None:
            on_record(rec)
        stop = _stop_reason(cfg, hist, epoch, hist.seconds)
        if stop is not None:
            hist.stopped = stop
            break
    model.load_state_dict(run.best_state)
    return hist


def _save(path: str | Path, model: MLP, opt: torch.optim.Optimizer,
          sched: torch.optim.lr_scheduler.LRScheduler | None, gen: torch.Generator,
          cfg: TrainConfig, run: _Run, epoch: int, stage: str, features: dict | None,
          prior: dict | None, output_min: float | None) -> None:
    """The epoch's checkpoint: the best weights as ``stage``, plus what resumes the run."""
    from grf_train.weights import save_training_checkpoint

    hist = run.hist
    save_training_checkpoint(
        path, stage, run.best_state,
        {"sizes": [model.n_in, *model.hidden, 1], "activation": model.activation_name},
        features=features, prior=prior, output_min=output_min,
        info={"epoch": epoch, "best_epoch": hist.best_epoch, "best_val_mse": hist.best_val_mse},
        resume={"model": model.state_dict(), "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict() if sched is not None else None,
                "best_state": run.best_state, "history": hist.to_dict(), "batch": run.batch,
                "checkpoint": run.checkpoint, "epoch": epoch, "rng": gen.get_state(),
                "config": cfg.to_dict(),
                "arch": {"n_in": model.n_in, "hidden": model.hidden,
                         "activation": model.activation_name}})


def model_from_checkpoint(ckpt: dict, best: bool = True) -> MLP:
    """Rebuild the model saved by :func:`fit` (best-validation weights by default)."""
    arch = ckpt["arch"]
    m = MLP(arch["n_in"], list(arch["hidden"]), arch["activation"])
    m.load_state_dict(ckpt["best_state"] if best else ckpt["model"])
    return m
