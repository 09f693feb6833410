"""One optimiser driver for every stage that minimises an energy: staged Adam then L-BFGS.

A stage hands :func:`minimize` a function ``energy() -> (E, terms)`` (``E`` a differentiable
scalar tensor, ``terms`` a mapping of named parts to log, e.g. ``{"E_pnc": ..., "E_so": ...}``),
its parameters (tensors or ``torch.optim`` parameter groups) and a list of :class:`Stage` s.
The driver

- runs the stages in order, each a fresh ``torch.optim.Adam`` (optionally with an exponential
  learning-rate decay over the stage) or ``torch.optim.LBFGS`` (one iteration per step, strong
  Wolfe line search by default);
- evaluates the energy in a NaN-guarded closure: a non-finite energy is not back-propagated (the
  closure returns a large constant, and the stage stops after that step); non-finite gradient
  entries are set to 0;
- keeps frozen elements fixed: ``masks`` maps a parameter to a bool tensor of its shape that is
  ``True`` where the element may move (gradients are zeroed elsewhere and the elements are
  restored after every step, so neither Adam's moments nor L-BFGS's curvature pairs move them);
- calls ``on_stage_start(stage_index, stage)`` before each stage (e.g. to freeze which terms
  take part, which keeps the energy continuous while it runs);
- builds one typed :class:`StepRecord` per iteration, hands it to ``callback`` and keeps every
  ``record_every``-th (and the last planned one) in the history;
- stops a stage early, if asked, when the energy has not fallen by more than ``tol``
  (relative) for ``patience`` iterations.

It knows nothing of any stage's data: depth pyramids (the surface stage), point sets and
silhouettes (the full-model stage) all enter as tensors. Ground floor: imports only torch and
the errors.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch

from torchrecon.errors import ShapeError

EnergyFn = Callable[[], tuple[torch.Tensor, Mapping[str, Any]]]


@dataclass(frozen=True)
class Stage:
    """One stage of the schedule.

    Attributes:
        optimizer: ``"adam"`` or ``"lbfgs"``.
        iters: iterations (optimizer steps) of the stage; 0 skips it.
        lr: learning rate; ``None`` keeps the parameter groups' own (Adam) or 1.0 (L-BFGS).
        lr_decay: Adam only: the learning rate falls by this factor over the stage
            (exponentially, ``lr_decay ** (1 / iters)`` per step); 1.0: constant.
        history_size: L-BFGS curvature pairs.
        line_search: L-BFGS line search (``"strong_wolfe"`` or ``None``).
        max_eval: L-BFGS energy evaluations per step (the line search's budget). Note that
            ``torch.optim.LBFGS``'s own default for one iteration per step is 1, which leaves
            the strong Wolfe search no room: it then stalls at the first trial step.
        name: the name in the records (default: ``optimizer``).
    """

    optimizer: str
    iters: int
    lr: float | None = None
    lr_decay: float = 1.0
    history_size: int = 20
    line_search: str | None = "strong_wolfe"
    max_eval: int = 25
    name: str | None = None

    def __post_init__(self) -> None:
        if self.optimizer not in ("adam", "lbfgs"):
            raise ShapeError(
                f"Stage.optimizer: expected 'adam' or 'lbfgs', found {self.optimizer!r}"
            )
        if int(self.iters) < 0:
            raise ShapeError(f"Stage.iters: expected a count >= 0, found {self.iters}")
        if not self.lr_decay > 0:
            raise ShapeError(f"Stage.lr_decay: expected a factor > 0, found {self.lr_decay}")

    @property
    def label(self) -> str:
        return self.name or self.optimizer


@dataclass
class StepRecord:
    """What one iteration reached.

    Attributes:
        stage: the stage's name (``"adam"``, ``"lbfgs"`` or :attr:`Stage.name`);
        stage_index: its position in the schedule;
        iteration: the iteration counted over all stages (0-based);
        stage_iteration: the iteration within the stage;
        energy: the energy at the last evaluation of the step;
        terms: the named parts the energy function reported, as floats;
        lr: the first parameter group's learning rate at the step.
    """

    stage: str
    stage_index: int
    iteration: int
    stage_iteration: int
    energy: float
    terms: dict[str, float] = field(default_factory=dict)
    lr: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class OptimResult:
    """The outcome of :func:`minimize`.

    Attributes:
        history: the kept :class:`StepRecord` s; iterations: iterations run over all stages;
        energy: the energy of the last finite evaluation (NaN if there was none);
        stopped: per stage, why it ended: ``"done"``, ``"non_finite"`` or ``"converged"``.
    """

    history: list[StepRecord]
    iterations: int
    energy: float
    stopped: list[str]


def _as_float(v: Any) -> float:
    return float(v.detach()) if isinstance(v, torch.Tensor) else float(v)


def _groups(params: Iterable[torch.Tensor] | Iterable[dict]) -> list[dict]:
    ps = list(params)
    if ps and isinstance(ps[0], dict):
        return [dict(g, params=list(g["params"])) for g in ps]
    return [{"params": ps}]


def _check_masks(masks: Mapping[torch.Tensor, torch.Tensor] | None, flat: list[torch.Tensor]):
    out: list[tuple[torch.Tensor, torch.Tensor]] = []
    if not masks:
        return out
    ids = {id(p) for p in flat}
    for p, m in masks.items():
        if id(p) not in ids:
            raise ShapeError("masks: expected masks of the optimised parameters, found another")
        if m.shape != p.shape or m.dtype != torch.bool:
            raise ShapeError(
                f"masks: expected a bool mask of shape {tuple(p.shape)}, found {m.dtype} "
                f"{tuple(m.shape)}"
            )
        out.append((p, m.to(p.device)))
    return out


class _Closure:
    """The NaN-guarded closure: zero grads, evaluate, back-propagate, clean the gradients."""

    def __init__(self, energy: EnergyFn, params: list[torch.Tensor], masks, bad_value: float):
        self.energy, self.params, self.masks, self.bad = energy, params, masks, bad_value
        self.last: tuple[float, dict[str, float]] | None = None

    def __call__(self) -> torch.Tensor:
        for p in self.params:
            p.grad = None
        E, terms = self.energy()
        if not bool(torch.isfinite(E)):
            self.last = None
            return torch.full_like(E.detach(), self.bad)
        E.backward()
        with torch.no_grad():
            for p in self.params:
                if p.grad is not None:
                    p.grad.nan_to_num_(0.0, 0.0, 0.0)
            for p, m in self.masks:
                if p.grad is not None:
                    p.grad.mul_(m)
        self.last = (float(E.detach()), {k: _as_float(v) for k, v in terms.items()})
        return E


def _make_optimizer(stage: Stage, groups: list[dict], flat: list[torch.Tensor]):
    if stage.optimizer == "adam":
        gs = [dict(g) for g in groups]
        if stage.lr is not None:
            for g in gs:
                g["lr"] = stage.lr
        opt = torch.optim.Adam(gs)
        sched = None
        if stage.lr_decay != 1.0:
            gamma = stage.lr_decay ** (1.0 / stage.iters)
            sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
        return opt, sched
    opt = torch.optim.LBFGS(
        flat,
        lr=1.0 if stage.lr is None else stage.lr,
        max_iter=1,
        max_eval=stage.max_eval,
        history_size=stage.history_size,
        line_search_fn=stage.line_search,
    )
    return opt, None


def minimize(
    energy: EnergyFn,
    params: Iterable[torch.Tensor] | Iterable[dict],
    stages: Sequence[Stage],
    *,
    masks: Mapping[torch.Tensor, torch.Tensor] | None = None,
    on_stage_start: Callable[[int, Stage], None] | None = None,
    callback: Callable[[StepRecord], None] | None = None,
    record_every: int = 1,
    tol: float | None = None,
    patience: int = 5,
    bad_value: float = 1e3,
) -> OptimResult:
    """Minimise ``energy()`` over ``params`` by the ``stages`` in order (see the module doc).

    Args:
        energy: ``() -> (E, terms)``: ``E`` a scalar tensor differentiable in the parameters,
            ``terms`` a mapping of named floats or scalar tensors recorded with each step.
        params: leaf tensors with ``requires_grad``, or ``torch.optim`` parameter groups (dicts
            with ``"params"`` and options such as ``"lr"``).
        stages: the schedule, e.g. ``[Stage("adam", 100, lr_decay=0.1), Stage("lbfgs", 20)]``.
        masks: ``{param: mask}`` bool masks of the parameters' shapes; ``False`` freezes an
            element.
        on_stage_start: called as ``on_stage_start(k, stage)`` before stage ``k`` runs.
        callback: called with every iteration's :class:`StepRecord` (a progress bar, a log).
        record_every: keep every n-th iteration (counted over all stages) and the last planned
            one in the history.
        tol, patience: with ``tol``, a stage stops when its energy has not fallen below
            ``(1 - tol)`` times its best for ``patience`` iterations in a row.
        bad_value: what the closure returns for a non-finite energy.

    Returns:
        an :class:`OptimResult`. The parameters hold the final values.
    """
    groups = _groups(params)
    flat = [p for g in groups for p in g["params"]]
    for p in flat:
        if not (isinstance(p, torch.Tensor) and p.requires_grad and p.is_leaf):
            raise ShapeError("params: expected leaf tensors with requires_grad=True")
    if int(record_every) < 1:
        raise ShapeError(f"record_every: expected a count >= 1, found {record_every}")
    mask_list = _check_masks(masks, flat)
    closure = _Closure(energy, flat, mask_list, bad_value)
    total = sum(int(s.iters) for s in stages)
    run = _Run(closure, mask_list, callback, record_every, total, tol, patience)
    stopped: list[str] = []
    for si, stage in enumerate(stages):
        if stage.iters <= 0:
            stopped.append("done")
            continue
        opt, sched = _make_optimizer(stage, groups, flat)
        if on_stage_start is not None:
            on_stage_start(si, stage)
        stopped.append(run.stage(si, stage, opt, sched))
    return OptimResult(run.history, run.it_total, run.last_energy, stopped)


class _Run:
    """The state of one :func:`minimize` call across its stages."""

    def __init__(self, closure, masks, callback, record_every, total, tol, patience):
        self.closure, self.masks, self.callback = closure, masks, callback
        self.record_every, self.total, self.tol, self.patience = record_every, total, tol, patience
        self.history: list[StepRecord] = []
        self.it_total = 0
        self.last_energy = math.nan

    def stage(self, si: int, stage: Stage, opt: torch.optim.Optimizer, sched) -> str:
        """Run one stage; returns why it ended."""
        keep = [(p, m, p.detach().clone()) for p, m in self.masks]
        best, since = math.inf, 0
        for k in range(int(stage.iters)):
            lr = float(opt.param_groups[0]["lr"])
            opt.step(self.closure)
            if keep:
                with torch.no_grad():
                    for p, m, p0 in keep:
                        p.copy_(torch.where(m, p, p0))
            if sched is not None:
                sched.step()
            if self.closure.last is None:
                return "non_finite"
            e, terms = self.closure.last
            self.last_energy = e
            rec = StepRecord(stage.label, si, self.it_total, k, e, terms, lr)
            if self.it_total % self.record_every == 0 or self.it_total == self.total - 1:
                self.history.append(rec)
            if self.callback is not None:
                self.callback(rec)
            self.it_total += 1
            if self.tol is not None:
                if e < (1.0 - self.tol) * best:  # best starts at inf: the first step counts
                    best, since = e, 0
                else:
                    since += 1
                    if since >= self.patience:
                        return "converged"
        return "done"


__all__ = ["Stage", "StepRecord", "OptimResult", "minimize"]
