"""Cheap shape checks for public entry points.

``check_shape(x, "B H W 3", "points")`` raises a one-line :class:`ShapeError` when ``x`` does not
match. Tokens of the spec:

- an integer literal (``3``) must match exactly;
- a name (``B``, ``H``) binds on first use and must be equal wherever it appears again, also
  across calls when a shared ``dims`` dict is passed;
- ``*`` matches any number (zero included) of leading dimensions; it may only come first.

The bound sizes are returned so callers can reuse them.
"""

from __future__ import annotations

import torch

from torchrecon.errors import ShapeError


def check_shape(
    x: torch.Tensor,
    spec: str,
    name: str = "tensor",
    dims: dict[str, int] | None = None,
) -> dict[str, int]:
    """Check that ``x`` has the shape ``spec`` and return the named sizes.

    Args:
        x: the tensor to check.
        spec: whitespace-separated tokens, e.g. ``"* H W 3"`` or ``"B N 3"``.
        name: what the tensor is, used in the error message.
        dims: sizes already bound by earlier checks (updated in place).

    Returns:
        The dict of named sizes (``dims`` if given).

    Raises:
        ShapeError: if ``x`` is not a tensor or its shape does not match.
    """
    if not isinstance(x, torch.Tensor):
        raise ShapeError(
            f"{name}: expected a torch.Tensor of shape ({spec}), found {type(x).__name__}"
        )
    tokens = spec.split()
    bound = {} if dims is None else dims
    star = bool(tokens) and tokens[0] == "*"
    fixed = tokens[1:] if star else tokens
    if "*" in fixed:
        raise ValueError(f"check_shape spec {spec!r}: '*' may only be the first token")
    shape = tuple(x.shape)
    if (star and len(shape) < len(fixed)) or (not star and len(shape) != len(fixed)):
        raise ShapeError(f"{name}: expected shape ({spec}), found {shape}")
    tail = shape[len(shape) - len(fixed) :]
    for tok, size in zip(fixed, tail):
        if tok.isdigit():
            if int(tok) != size:
                raise ShapeError(
                    f"{name}: expected shape ({spec}), found {shape} (dim {tok} is {size})"
                )
        elif tok in bound:
            if bound[tok] != size:
                raise ShapeError(
                    f"{name}: expected shape ({spec}) with {tok}={bound[tok]}, found {shape}"
                )
        else:
            bound[tok] = size
    return bound


def check_finite(x: torch.Tensor, name: str = "tensor") -> None:
    """Raise :class:`ShapeError` if ``x`` holds NaN or Inf, saying how many and where the first is."""
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        first = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ShapeError(
            f"{name}: expected finite values, found {int(bad.sum())} NaN/Inf (first at {first})"
        )


def check_same_device_dtype(*tensors: torch.Tensor, names: tuple[str, ...] | None = None) -> None:
    """Raise :class:`ShapeError` unless all tensors share one device and one dtype."""
    if not tensors:
        return
    names = names or tuple(f"arg{i}" for i in range(len(tensors)))
    ref = tensors[0]
    for t, n in zip(tensors[1:], names[1:]):
        if t.device != ref.device or t.dtype != ref.dtype:
            raise ShapeError(
                f"{n}: expected dtype {ref.dtype} on device {ref.device} like {names[0]}, found dtype {t.dtype} on device {t.device}"
            )


__all__ = ["check_shape", "check_finite", "check_same_device_dtype"]
