"""A small test base for tensor ops: device, dtype, batch and gradient checks.

Modelled on kornia's ``BaseTester``. An op test subclasses :class:`OpTester` (in a class whose
name starts with ``Test`` so pytest collects it) and says how to build inputs; the base then runs

- ``test_smoke``: the op runs on every device and dtype of the ``device``/``dtype`` fixtures and
  every floating output follows the inputs' dtype, every output their device;
- ``test_cardinality``: the output shapes are the ones :meth:`OpTester.expected_shapes` states;
- ``test_batch``: a batch of ``B`` gives the same answer as ``B`` single calls;
- ``test_gradcheck``: ``torch.autograd.gradcheck`` in float64 where the op is differentiable.

Subclasses add their own known-answer and exception tests. The helpers (:func:`assert_follows`,
:func:`assert_batch_invariant`, :func:`gradcheck`, :func:`assert_close`, :func:`tensors_of`)
are usable on their own from any test.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import pytest
import torch

CUDA_SKIP_REASON = "CUDA is not available on this machine"

#: ``device`` parametrisation: CPU always, CUDA shown as skipped where there is none.
DEVICE_PARAMS = [
    pytest.param("cpu", id="cpu"),
    pytest.param(
        "cuda",
        id="cuda",
        marks=pytest.mark.skipif(not torch.cuda.is_available(), reason=CUDA_SKIP_REASON),
    ),
]

#: ``dtype`` parametrisation.
DTYPE_PARAMS = [
    pytest.param(torch.float32, id="float32"),
    pytest.param(torch.float64, id="float64"),
]

#: Default comparison tolerances per dtype ``(rtol, atol)``, as in kornia's ``assert_close``.
TOLERANCES = {
    torch.float16: (1e-3, 1e-3),
    torch.bfloat16: (1.6e-2, 1e-5),
    torch.float32: (1.3e-6, 1e-5),
    torch.float64: (1e-7, 1e-7),
}


def tensors_of(obj: Any, prefix: str = "out") -> Iterator[tuple[str, torch.Tensor]]:
    """Every tensor inside ``obj`` (tensors, tuples/lists, dicts, dataclasses), with its path."""
    if isinstance(obj, torch.Tensor):
        yield prefix, obj
    elif isinstance(obj, (tuple, list)):
        for i, v in enumerate(obj):
            yield from tensors_of(v, f"{prefix}[{i}]")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from tensors_of(v, f"{prefix}[{k!r}]")
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            yield from tensors_of(getattr(obj, f.name), f"{prefix}.{f.name}")


def assert_follows(out: Any, device: torch.device | str, dtype: torch.dtype) -> None:
    """Every tensor in ``out`` lies on ``device``; every floating one has ``dtype``.

    Integer and bool outputs (indices, masks) only need the device. Fails if ``out`` holds no
    tensor at all (a check that cannot fail is no check)."""
    device = torch.device(device)
    found = list(tensors_of(out))
    assert found, f"no tensor in the output ({type(out).__name__})"
    for name, t in found:
        assert t.device.type == device.type, f"{name}: on {t.device}, expected {device}"
        if t.is_floating_point():
            assert t.dtype == dtype, f"{name}: dtype {t.dtype}, expected {dtype}"
        elif t.is_complex():
            want = torch.complex128 if dtype == torch.float64 else torch.complex64
            assert t.dtype == want, f"{name}: dtype {t.dtype}, expected {want}"


def assert_close(
    actual: Any,
    expected: Any,
    rtol: float | None = None,
    atol: float | None = None,
    msg: str = "",
) -> None:
    """``torch.testing.assert_close`` over every tensor of two outputs, with per-dtype defaults
    (:data:`TOLERANCES`) when no tolerance is given."""
    a, e = list(tensors_of(actual)), list(tensors_of(expected))
    assert [n for n, _ in a] == [n for n, _ in e], f"{msg}: outputs differ in structure"
    assert a, f"{msg}: no tensor to compare"
    for (name, x), (_, y) in zip(a, e):
        if not x.is_floating_point() and not x.is_complex():
            r, t = 0.0, 0.0  # indices and masks: exact
        elif rtol is None and atol is None:
            r, t = TOLERANCES.get(x.dtype, (1e-7, 1e-7))
        else:
            r, t = rtol or 0.0, atol or 0.0
        torch.testing.assert_close(
            x, y, rtol=r, atol=t, equal_nan=True, msg=lambda m, n=name: f"{msg} {n}: {m}"
        )


def _take(obj: Any, index: int, dim: int) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.select(dim, index).unsqueeze(dim)
    if isinstance(obj, (tuple, list)):
        return type(obj)(_take(v, index, dim) for v in obj)
    if isinstance(obj, dict):
        return {k: _take(v, index, dim) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.replace(
            obj,
            **{f.name: _take(getattr(obj, f.name), index, dim) for f in dataclasses.fields(obj)},
        )
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot index a {type(obj).__name__} along a batch dimension")


def assert_batch_invariant(
    op: Callable[..., Any],
    inputs: Sequence[Any],
    batch_dims: Sequence[int | None],
    out_dim: int = 0,
    select: Callable[[Any, int], Any] | None = None,
    rtol: float | None = None,
    atol: float | None = None,
) -> None:
    """``op(*inputs)`` on a batch equals the ``B`` calls on its single items.

    Args:
        op: the op under test.
        inputs: its positional arguments, the batched ones holding ``B`` items.
        batch_dims: per argument, the dimension that holds the batch (None: shared, not split).
        out_dim: the batch dimension of every output tensor (used unless ``select`` is given).
        select: ``select(out, i)`` the ``i``-th item of a batched output, in the form a single
            call returns (for outputs that are not plain tensors/tuples/dicts).
    """
    sizes = {
        a.shape[d] for a, d in zip(inputs, batch_dims) if d is not None and hasattr(a, "shape")
    }
    assert len(sizes) == 1, f"batched inputs disagree on the batch size: {sorted(sizes)}"
    (batch,) = sizes
    assert batch > 1, "a batch invariance test needs a batch of at least 2"
    full = op(*inputs)
    for i in range(batch):
        single = [a if d is None else _take(a, i, d) for a, d in zip(inputs, batch_dims)]
        got = op(*single)
        want = select(full, i) if select is not None else _take(full, i, out_dim)
        assert_close(got, want, rtol=rtol, atol=atol, msg=f"batch item {i}")


def gradcheck(
    op: Callable[..., Any],
    inputs: Sequence[torch.Tensor],
    *,
    atol: float = 1e-6,
    rtol: float = 1e-4,
    eps: float = 1e-6,
    **kwargs: Any,
) -> bool:
    """``torch.autograd.gradcheck`` of ``op`` on float64 copies of ``inputs`` (floating ones
    require grad); non-floating outputs of ``op`` are dropped before the check."""
    args = [
        x.detach().to(torch.float64).clone().requires_grad_(True) if x.is_floating_point() else x
        for x in inputs
    ]

    def floating(*a: torch.Tensor) -> tuple[torch.Tensor, ...]:
        outs = tuple(t for _, t in tensors_of(op(*a)) if t.is_floating_point())
        assert outs, "the op has no floating output to check"
        return outs

    return torch.autograd.gradcheck(floating, args, atol=atol, rtol=rtol, eps=eps, **kwargs)


class OpTester:
    """Base of the per-op device/dtype/batch/gradient tests (see the module doc).

    Subclasses implement :meth:`op` and :meth:`inputs`; set ``batch_dims`` (per input, the batch
    dimension or None) to enable ``test_batch``, ``differentiable = True`` (and optionally
    ``grad_inputs``, the indices of the inputs to check) to enable ``test_gradcheck``, and
    override :meth:`expected_shapes` to enable ``test_cardinality``.
    """

    batch_dims: Sequence[int | None] | None = None
    out_dim: int = 0
    batch_size: int = 3
    differentiable: bool = False
    grad_inputs: Sequence[int] | None = None
    #: tolerances of the batch comparison (None: per-dtype defaults)
    batch_rtol: float | None = None
    batch_atol: float | None = None
    gradcheck_kwargs: dict[str, Any] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Generate only the generic tests that apply to this op: a test that would only ever
        skip is not a test (an op without a batch gets no ``test_batch``, and so on)."""
        super().__init_subclass__(**kwargs)
        if cls.expected_shapes is OpTester.expected_shapes:
            cls.test_cardinality = None  # type: ignore[assignment]
        if cls.batch_dims is None:
            cls.test_batch = None  # type: ignore[assignment]
        if not cls.differentiable:
            cls.test_gradcheck = None  # type: ignore[assignment]

    def op(self, *inputs: Any) -> Any:
        raise NotImplementedError

    def inputs(self, batch: int, device: torch.device, dtype: torch.dtype) -> tuple[Any, ...]:
        """Positional arguments of :meth:`op` holding ``batch`` items, on ``device`` in ``dtype``."""
        raise NotImplementedError

    def expected_shapes(self, batch: int) -> list[tuple[int, ...]] | None:
        """Shapes of the output tensors (in :func:`tensors_of` order) for a batch, or None."""
        return None

    def canonical(self, out: Any) -> Any:
        """The form of an output that ``test_batch`` compares (default: the output itself);
        e.g. dense weights for a sparse top-K answer whose near-zero slots are arbitrary."""
        return out

    def select(self, out: Any, index: int) -> Any:
        """The ``index``-th item of a batched output, in the form a single call returns."""
        return _take(out, index, self.out_dim)

    def generator(self, seed: int = 0) -> torch.Generator:
        return torch.Generator().manual_seed(seed)

    # ------------------------------------------------------------------ the generic tests
    def test_smoke(self, device: torch.device, dtype: torch.dtype) -> None:
        out = self.op(*self.inputs(self.batch_size, device, dtype))
        assert_follows(out, device, dtype)
        for name, t in tensors_of(out):
            if t.is_floating_point():
                assert not bool(torch.isnan(t).all()), f"{name}: all NaN"

    def test_cardinality(self) -> None:
        want = self.expected_shapes(self.batch_size)
        assert want is not None, f"{type(self).__name__}.expected_shapes returned None"
        out = self.op(*self.inputs(self.batch_size, torch.device("cpu"), torch.float32))
        got = [tuple(t.shape) for _, t in tensors_of(out)]
        assert got == [tuple(s) for s in want]

    def test_batch(self, dtype: torch.dtype) -> None:
        assert_batch_invariant(
            lambda *a: self.canonical(self.op(*a)),
            self.inputs(self.batch_size, torch.device("cpu"), dtype),
            self.batch_dims,
            select=self.select,
            rtol=self.batch_rtol,
            atol=self.batch_atol,
        )

    def test_gradcheck(self, device: torch.device) -> None:
        args = list(self.inputs(2, device, torch.float64))
        which = (
            set(self.grad_inputs)
            if self.grad_inputs is not None
            else {i for i, a in enumerate(args) if isinstance(a, torch.Tensor)}
        )
        tensor_idx = [
            i
            for i, a in enumerate(args)
            if i in which and isinstance(a, torch.Tensor) and a.is_floating_point()
        ]
        assert tensor_idx, "no floating tensor input to check"

        def op_of(*ts: torch.Tensor) -> Any:
            full = list(args)
            for i, t in zip(tensor_idx, ts):
                full[i] = t
            return self.op(*full)

        assert gradcheck(op_of, [args[i] for i in tensor_idx], **self.gradcheck_kwargs)


__all__ = [
    "CUDA_SKIP_REASON",
    "DEVICE_PARAMS",
    "DTYPE_PARAMS",
    "OpTester",
    "TOLERANCES",
    "assert_batch_invariant",
    "assert_close",
    "assert_follows",
    "gradcheck",
    "tensors_of",
]
