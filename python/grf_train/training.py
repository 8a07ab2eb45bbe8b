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

from grf_train.atomic import atomic_path, write_text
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


def atomic_save(obj: object, path: str | Path) -> None:
    """``torch.save`` to a temporary file in the same directory, then rename over ``path``."""
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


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


def fit(model: MLP, x_train: torch.Tensor, y_train: torch.Tensor,
        x_val: torch.Tensor | None, y_val: torch.Tensor | None, cfg: TrainConfig,
        checkpoint_path: str | Path | None = None, progress: bool = True,
        desc: str = "train", on_epoch: Callable[[int, MLP], None] | None = None,
        resume: dict | None = None, stage: str = "stage1",
        features: dict | None = None, prior: dict | None = None,
        w_train: torch.Tensor | None = None, output_min: float | None = None) -> History:
    """Train ``model`` in place; on return it holds the best-validation weights.

    Normalisation must be set on the model beforehand. The loss is the MSE of the normalised
    output; with ``w_train`` (one non-negative weight per training row) each batch's loss is the
    weighted mean of the squared errors (and so is the reported ``train_mse``). Without
    validation data the last epoch is kept. The checkpoint follows ``grf-ckpt/1``
    (``grf_train.weights``): ``stage`` holds the best weights so far, so ``grf-train export
    --checkpoint`` can use it after an interrupt; the rest resumes training.
    With a stage-1 ``prior`` spec (``grf_train.prior``), ``y_*`` are the residuals the network
    learns and the checkpoint records the spec, so the exported model adds the prior back;
    ``output_min`` (N) is recorded likewise as the stage's output floor (training ignores it).
    """
    cfg.check()
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    params = list(model.parameters())
    if cfg.weight_decay > 0:
        opt: torch.optim.Optimizer = torch.optim.AdamW(params, lr=cfg.lr,
                                                       weight_decay=cfg.weight_decay)
    else:
        opt = torch.optim.Adam(params, lr=cfg.lr)
    n = len(x_train)
    if n == 0:
        raise ValueError("no training rows")
    if w_train is not None and (len(w_train) != n or bool((w_train < 0).any())
                                or not bool(torch.isfinite(w_train).all())):
        raise ValueError("w_train needs one finite, non-negative weight per training row")
    batch = min(cfg.batch, n)
    steps_per_epoch = math.ceil(n / batch)
    sched: torch.optim.lr_scheduler.LRScheduler | None = None
    if cfg.schedule == "onecycle":
        if cfg.adaptive:
            raise ValueError("the onecycle schedule needs a fixed batch size")
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr,
                                                    total_steps=cfg.epochs * steps_per_epoch)
    elif cfg.schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    elif cfg.schedule != "constant":
        raise ValueError(f"unknown schedule {cfg.schedule!r}: constant | onecycle | cosine")
    out_var = float(model.out_std.item()) ** 2
    hist = History()
    checkpoint = cfg.checkpoint
    start_epoch = 0
    best_state = copy.deepcopy(model.state_dict())
    if resume is not None:
        try:
            model.load_state_dict(resume["model"])
            opt.load_state_dict(resume["optimizer"])
            if sched is not None and resume.get("scheduler") is not None:
                sched.load_state_dict(resume["scheduler"])
            best_state = resume["best_state"]
            hist = History(**resume["history"])
            batch, checkpoint = resume["batch"], resume["checkpoint"]
            start_epoch = resume["epoch"] + 1
            gen.set_state(resume["rng"])
        except (KeyError, RuntimeError, TypeError, ValueError) as exc:
            lines = str(exc).strip().splitlines()
            why = lines[-1].strip() if lines else type(exc).__name__
            raise ValueError(f"{checkpoint_path or 'the checkpoint'}: cannot resume this run from "
                             f"it ({why}); resume with the network, schedule and batch it was "
                             "trained with") from exc
    t0 = time.perf_counter() - hist.seconds
    bar = tqdm(range(start_epoch, cfg.epochs), desc=desc, disable=not progress, leave=False,
               unit="epoch")
    for epoch in bar:
        model.train()
        perm = torch.randperm(n, generator=gen)
        total, count = 0.0, 0
        xn_all = (x_train - model.in_mean) / model.in_std
        yn_all = (y_train - model.out_mean) / model.out_std
        for i in range(0, n, batch):
            idx = perm[i:i + batch]
            pred = model.forward_normalised(xn_all[idx])
            sq = (pred - yn_all[idx]).pow(2)
            if w_train is None:
                loss = sq.mean()
            else:
                w = w_train[idx]
                loss = (w * sq).sum() / w.sum().clamp_min(1e-12)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched is not None and cfg.schedule == "onecycle":
                sched.step()
            total += float(loss.item()) * len(idx)
            count += len(idx)
        if sched is not None and cfg.schedule == "cosine":
            sched.step()
            if cfg.max_seconds > 0:
                anneal_by_time(opt, cfg, epoch + 1, time.perf_counter() - t0)
        train_mse = total / count * out_var
        rec = {"epoch": epoch, "batch": batch, "train_mse": train_mse,
               "lr": opt.param_groups[0]["lr"]}
        if x_val is not None and y_val is not None and len(x_val):
            pv = predict(model, x_val)
            val_mse = float(np.mean((pv - y_val.double().numpy()) ** 2))
            rec["val_mse"] = val_mse
            if val_mse < hist.best_val_mse:
                hist.best_val_mse = val_mse
                hist.best_epoch = epoch
                best_state = copy.deepcopy(model.state_dict())
        else:
            hist.best_epoch = epoch
            hist.best_val_mse = train_mse
            best_state = copy.deepcopy(model.state_dict())
        elapsed = time.perf_counter() - t0
        rec["seconds"] = elapsed
        hist.epochs.append(rec)
        hist.seconds = elapsed
        bar.set_postfix(batch=batch, train=f"{train_mse:.3g}",
                        val=f"{rec.get('val_mse', float('nan')):.3g}")
        # the paper's adaptive batch size
        if cfg.adaptive and train_mse < checkpoint:
            checkpoint *= cfg.checkpoint_factor
            batch = min(batch * cfg.batch_factor, cfg.max_batch, n)
        if checkpoint_path is not None:
            atomic_save({"format": "grf-ckpt/1", stage: best_state,
                         f"{stage}_arch": {"sizes": [model.n_in, *model.hidden, 1],
                                           "activation": model.activation_name},
                         f"{stage}_features": features,
                         f"{stage}_prior": prior,
                         f"{stage}_output_min": output_min,
                         "info": {"epoch": epoch, "best_epoch": hist.best_epoch,
                                  "best_val_mse": hist.best_val_mse},
                         "model": model.state_dict(), "optimizer": opt.state_dict(),
                         "scheduler": sched.state_dict() if sched is not None else None,
                         "best_state": best_state, "history": hist.to_dict(),
                         "batch": batch, "checkpoint": checkpoint, "epoch": epoch,
                         "rng": gen.get_state(), "config": cfg.to_dict(),
                         "arch": {"n_in": model.n_in, "hidden": model.hidden,
                                  "activation": model.activation_name}},
                        checkpoint_path)
        if on_epoch is not None:
            on_epoch(epoch, model)
        target_hit = cfg.target_rmse > 0 and math.sqrt(hist.best_val_mse) < cfg.target_rmse
        if target_hit and hist.seconds_to_target is None:
            hist.seconds_to_target = elapsed
            hist.stopped = "target"
            break
        if cfg.patience > 0 and epoch - hist.best_epoch >= cfg.patience:
            hist.stopped = "patience"
            break
        if cfg.max_seconds > 0 and elapsed > cfg.max_seconds:
            hist.stopped = "time"
            break
    model.load_state_dict(best_state)
    return hist


def model_from_checkpoint(ckpt: dict, best: bool = True) -> MLP:
    """Rebuild the model saved by :func:`fit` (best-validation weights by default)."""
    arch = ckpt["arch"]
    m = MLP(arch["n_in"], list(arch["hidden"]), arch["activation"])
    m.load_state_dict(ckpt["best_state"] if best else ckpt["model"])
    return m
