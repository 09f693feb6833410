"""The environment matte: extraction from a capture, compositing, screen points, save/load.

Per camera pixel and colour channel (channels are solved separately so dispersion survives):

    ``C = F + rho * sum_{r, c} W_row(r) W_col(c) B(r, c)``

``F`` is the ambient term and ``rho`` the attenuation times the monitor's brightness: the
black-frame image and the white-minus-black image, re-estimated from every frame where the solved
transport explains the frames (:func:`refit_reference`), ``W_row``/``W_col`` the separable light transport, stored sparsely as the
top-``K`` lines and weights (each summing to 1) per pixel-channel. ``B`` is the *linear* light of
the monitor image in units of its white (``display ** gamma``).

File format (docs/formats-matting.md): one ``.npz`` with the arrays and a JSON ``header``
(format ``torchrecon.matte``, version 1), written atomically.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from torchrecon.config import check_header, check_keys, convert
from torchrecon.errors import FormatError, ShapeError
from torchrecon.image_values import STORED_MAX, to_unit_float_tensor
from torchrecon.matting.config import SOLVER_NAMES, MattingConfig
from torchrecon.matting.dft import solve_dft
from torchrecon.matting.patterns import emitted
from torchrecon.matting.plan import CapturePlan
from torchrecon.matting.solvers import LineSolution, solve_fista, solve_greedy
from torchrecon.shape_check import check_finite, check_shape

MATTE_FORMAT = "torchrecon.matte"
MATTE_VERSION = 2  # 2 adds row_len / col_len (box slots); written only where a slot spans lines
MATTE_VERSIONS = (1, 2)  # read

FLAG_DARK = 1  # white - black below the dark threshold: the pixel sees (almost) no monitor light
FLAG_SATURATED = 2  # some frame reached the saturation level: the signal is clipped
FLAG_RESIDUAL = 4  # the sparse model does not explain the frames (residual above the limit)
FLAG_EMPTY = 8  # the solver found no positive weight


#: the per-pixel arrays of a :class:`Matte` (batch ``(H, W, C)``; the slot lengths aside)
_PIXEL_FIELDS = ("F", "rho", "row_idx", "row_w", "col_idx", "col_w", "valid", "flags", "residual")


@dataclass
class Matte:
    """An environment matte of one view.

    Attributes:
        F: ``(H, W, C)`` ambient term (black frame, or its fit over all frames), linear.
        rho: ``(H, W, C)`` white minus black (or its fit over all frames), linear.
        row_idx, col_idx: ``(H, W, C, K)`` long, monitor row / column of each slot (its first
            line).
        row_w, col_w: ``(H, W, C, K)`` weights (sum 1 per pixel-channel where solved, else 0).
        valid: ``(H, W, C)`` bool, no flag raised.
        flags: ``(H, W, C)`` uint8 bit mask of ``FLAG_*``.
        residual: ``(H, W, C)`` RMS residual of the coded frames (linear camera units).
        n_rows, n_cols: monitor resolution; gamma: monitor gamma (display -> linear).
        meta: free-form information (solver, images, timings, plan seed ...).
        row_len, col_len: ``(H, W, C, K)`` long or None: lines of each slot (a slot of ``L``
            lines spreads its weight evenly over ``idx .. idx + L - 1``: a wide footprint as a
            few boxes); None: one line each.
    """

    F: torch.Tensor
    rho: torch.Tensor
    row_idx: torch.Tensor
    row_w: torch.Tensor
    col_idx: torch.Tensor
    col_w: torch.Tensor
    valid: torch.Tensor
    flags: torch.Tensor
    residual: torch.Tensor
    n_rows: int
    n_cols: int
    gamma: float = 2.2
    meta: dict = field(default_factory=dict)
    row_len: torch.Tensor | None = None
    col_len: torch.Tensor | None = None

    def __post_init__(self) -> None:
        dims = check_shape(self.F, "H W C", "Matte.F")
        check_shape(self.rho, "H W C", "Matte.rho", dims)
        for name in ("row_idx", "row_w", "col_idx", "col_w"):
            check_shape(getattr(self, name), "H W C K", f"Matte.{name}", dims)
        for name in ("row_len", "col_len"):
            if getattr(self, name) is not None:
                check_shape(getattr(self, name), "H W C K", f"Matte.{name}", dims)
        for name in ("valid", "flags", "residual"):
            check_shape(getattr(self, name), "H W C", f"Matte.{name}", dims)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.F.shape)  # type: ignore[return-value]

    @property
    def wide(self) -> bool:
        """Some slot spans more than one line (the matte needs format version 2)."""
        return any(t is not None and bool((t > 1).any()) for t in (self.row_len, self.col_len))

    def lengths(self, axis: str) -> torch.Tensor:
        """``(H, W, C, K)`` long, lines per slot of ``axis`` (``"row"`` or ``"col"``; 1 for a
        matte without box slots)."""
        t = self.row_len if axis == "row" else self.col_len
        idx = self.row_idx if axis == "row" else self.col_idx
        return torch.ones_like(idx) if t is None else t

    def rows(self, a: int, b: int) -> Matte:
        """The camera rows ``a:b`` of the matte (every per-pixel array sliced)."""
        cut = {n: getattr(self, n)[a:b] for n in _PIXEL_FIELDS}
        for n in ("row_len", "col_len"):
            t = getattr(self, n)
            cut[n] = None if t is None else t[a:b]
        return Matte(
            **cut, n_rows=self.n_rows, n_cols=self.n_cols, gamma=self.gamma, meta=self.meta
        )

    @classmethod
    def cat(cls, parts: Sequence[Matte]) -> Matte:
        """Mattes of consecutive camera-row bands of one view joined along the rows (what
        :meth:`rows` cuts): ``(H_i, W, C)`` each -> ``(sum H_i, W, C)``. The slot lengths are
        kept (1 for the lines of a part without box slots); the monitor size, gamma and meta
        are the first part's.

        Raises:
            ShapeError: no parts, or parts of other monitors, widths, channels or slots.
        """
        if not parts:
            raise ShapeError("Matte.cat: expected at least one matte, found none")
        p0 = parts[0]
        for i, p in enumerate(parts):
            if (p.n_rows, p.n_cols) != (p0.n_rows, p0.n_cols) or (
                p.row_idx.shape[1:] != p0.row_idx.shape[1:]
                or p.col_idx.shape[1:] != p0.col_idx.shape[1:]
            ):
                raise ShapeError(
                    f"Matte.cat: expected parts of part 0's (W, C, K) and monitor, "
                    f"{tuple(p0.row_idx.shape[1:])} and {p0.n_cols}x{p0.n_rows}; found part {i} "
                    f"with {tuple(p.row_idx.shape[1:])}/{tuple(p.col_idx.shape[1:])} and "
                    f"{p.n_cols}x{p.n_rows}"
                )
        f = {n: torch.cat([getattr(p, n) for p in parts]) for n in _PIXEL_FIELDS}
        for n, axis in (("row_len", "row"), ("col_len", "col")):
            none = all(getattr(p, n) is None for p in parts)
            f[n] = None if none else torch.cat([p.lengths(axis) for p in parts])
        return cls(**f, n_rows=p0.n_rows, n_cols=p0.n_cols, gamma=p0.gamma, meta=dict(p0.meta))

    # ------------------------------------------------------------------ use
    def composite_linear(self, light: torch.Tensor, chunk: int = 1 << 16) -> torch.Tensor:
        """The photograph for a monitor showing the linear ``light``.

        Args:
            light: ``(n_rows, n_cols, C)`` linear light in units of the monitor's white.
            chunk: pixel-channels per gather (bounded memory: ``chunk * K * K`` elements).

        Returns:
            ``(H, W, C)`` linear image ``F + rho * sum W_row W_col light`` (not clipped).
        """
        h, w, c = self.shape
        check_shape(light, f"{self.n_rows} {self.n_cols} {c}", "background")
        light = light.to(self.F.device, self.F.dtype)
        flat = light.permute(2, 0, 1).reshape(-1)  # channel-major
        k = self.row_idx.shape[-1]
        ri = self.row_idx.reshape(-1, k)
        ci = self.col_idx.reshape(-1, k)
        rw = self.row_w.reshape(-1, k).to(light.dtype)
        cw = self.col_w.reshape(-1, k).to(light.dtype)
        chan = torch.arange(c, device=light.device).repeat(h * w) * (self.n_rows * self.n_cols)
        out = torch.empty(h * w * c, dtype=light.dtype, device=light.device)
        step = max(1, int(chunk))
        for a in range(0, ri.shape[0], step):
            b = min(a + step, ri.shape[0])
            idx = chan[a:b, None, None] + ri[a:b, :, None] * self.n_cols + ci[a:b, None, :]
            vals = flat[idx]  # (p, K, K)
            out[a:b] = torch.einsum("pk,pkl,pl->p", rw[a:b], vals, cw[a:b])
        if self.wide:
            rl = self.lengths("row").reshape(-1, k)
            cl = self.lengths("col").reshape(-1, k)
            sel = torch.nonzero(((rl > 1) | (cl > 1)).any(-1)).flatten()
            out[sel] = self._box_composite(light, sel, ri, rl, rw, ci, cl, cw, chunk)
        return self.F + self.rho * out.reshape(h, w, c)

    def _box_composite(self, light, sel, ri, rl, rw, ci, cl, cw, chunk: int) -> torch.Tensor:
        """``sum_ab row_w[a] col_w[b] mean(light over the box a x b)`` for the pixel-channels
        ``sel`` by a summed-area table of ``light`` (float64): ``(len(sel),)``."""
        nr, nc, c = light.shape
        sat = torch.zeros(c, nr + 1, nc + 1, dtype=torch.float64, device=light.device)
        sat[:, 1:, 1:] = light.permute(2, 0, 1).double().cumsum(1).cumsum(2)
        flat = sat.reshape(-1)
        chan = (sel % c) * ((nr + 1) * (nc + 1))
        out = torch.empty(sel.numel(), dtype=light.dtype, device=light.device)
        step = max(1, int(chunk) // 4)
        for a in range(0, sel.numel(), step):
            s = sel[a : a + step]
            r0, r1 = ri[s][:, :, None], (ri[s] + rl[s])[:, :, None]
            c0, c1 = ci[s][:, None, :], (ci[s] + cl[s])[:, None, :]
            ch = chan[a : a + step, None, None]

            def at(r, q, ch=ch):
                return flat[ch + r * (nc + 1) + q]

            box = at(r1, c1) - at(r0, c1) - at(r1, c0) + at(r0, c0)
            area = (rl[s][:, :, None] * cl[s][:, None, :]).clamp_min(1).double()
            vals = (box / area).to(light.dtype)
            out[a : a + step] = torch.einsum("pk,pkl,pl->p", rw[s], vals, cw[s])
        return out

    def composite(self, background: torch.Tensor, chunk: int = 1 << 16) -> torch.Tensor:
        """The photograph the camera would take with ``background`` on the monitor.

        Args:
            background: ``(n_rows, n_cols, C)`` DISPLAY values in [0, 1] (what the monitor is
                sent; it emits ``value ** gamma``).

        Returns:
            ``(H, W, C)`` linear image clipped to [0, 1].
        """
        check_shape(background, f"{self.n_rows} {self.n_cols} {self.shape[2]}", "background")
        light = emitted(background, self.gamma)
        return self.composite_linear(light, chunk).clamp(0.0, 1.0)

    def screen_points(self) -> torch.Tensor:
        """Expected monitor coordinate per pixel-channel: ``(H, W, C, 2)`` (row, col).

        Pixel centres are at integer coordinates; 0 where the pixel-channel has no weight (use
        ``valid``)."""
        dt = self.row_w.dtype
        rc = self.row_idx.to(dt) + (self.lengths("row") - 1).to(dt) / 2  # slot centres
        cc = self.col_idx.to(dt) + (self.lengths("col") - 1).to(dt) / 2
        r = (self.row_w * rc).sum(-1)
        c = (self.col_w * cc).sum(-1)
        return torch.stack([r, c], -1)

    def summary(self) -> dict:
        """Counts of PIXELS (not pixel-channels) and the mean residual of the valid pixel-channels.

        ``solved``: pixels with at least one channel that sees the monitor (not dark);
        ``invalid``: pixels with at least one invalid channel; ``dark``, ``saturated``,
        ``residual_flagged``, ``empty``: pixels with at least one channel so flagged.
        """
        inv = ~self.valid.all(-1)
        fl = self.flags
        solved = ~((fl & FLAG_DARK) > 0).all(-1)
        res = self.residual[self.valid]
        return {
            "pixels": int(inv.numel()),
            "solved": int(solved.sum()),
            "invalid": int(inv.sum()),
            "dark": int(((fl & FLAG_DARK) > 0).any(-1).sum()),
            "saturated": int(((fl & FLAG_SATURATED) > 0).any(-1).sum()),
            "residual_flagged": int(((fl & FLAG_RESIDUAL) > 0).any(-1).sum()),
            "empty": int(((fl & FLAG_EMPTY) > 0).any(-1).sum()),
            "mean_residual": float(res.mean()) if res.numel() else float("nan"),
        }

    # ------------------------------------------------------------------ disk
    def save(self, path: str | os.PathLike) -> Path:
        """Write the matte atomically as ``.npz`` (suffix added if missing); returns the path."""
        from torchrecon.fileio import atomic_save_npz

        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        big = max(self.n_rows, self.n_cols) > 32767
        it = np.int32 if big else np.int16
        wide = self.wide
        header = {
            "format": MATTE_FORMAT,
            "version": MATTE_VERSION if wide else 1,
            "shape": list(self.shape),
            "k": int(self.row_idx.shape[-1]),
            "n_rows": int(self.n_rows),
            "n_cols": int(self.n_cols),
            "gamma": float(self.gamma),
            "meta": self.meta,
        }

        def f32(t):
            return t.detach().to("cpu", torch.float32).numpy()

        extra = {}
        if wide:  # version 2: the slot lengths (a version-1 matte has one line per slot)
            lt = np.int32 if max(self.n_rows, self.n_cols) > 65535 else np.uint16
            extra = {
                "row_len": self.lengths("row").cpu().numpy().astype(lt),
                "col_len": self.lengths("col").cpu().numpy().astype(lt),
            }
        atomic_save_npz(
            path,
            **extra,
            header=np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8),
            F=f32(self.F),
            rho=f32(self.rho),
            row_idx=self.row_idx.cpu().numpy().astype(it),
            row_w=f32(self.row_w),
            col_idx=self.col_idx.cpu().numpy().astype(it),
            col_w=f32(self.col_w),
            flags=self.flags.cpu().numpy().astype(np.uint8),
            residual=f32(self.residual),
        )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Matte:
        """Read a matte written by :meth:`save`; :class:`FormatError` on a bad file."""
        path = Path(path)
        if not path.is_file() and path.with_name(path.name + ".npz").is_file():
            path = path.with_name(path.name + ".npz")
        if not path.is_file():
            raise FormatError(f"matte: expected a file at {path}, found none")
        try:
            data = np.load(path, allow_pickle=False)
            header = json.loads(bytes(data["header"]).decode("utf-8"))
        except (KeyError, ValueError, OSError) as exc:
            raise FormatError(f"{path}: not a torchrecon matte ({exc})") from None
        version = check_header(header, MATTE_FORMAT, MATTE_VERSIONS, str(path), "matte")
        need = ("F", "rho", "row_idx", "row_w", "col_idx", "col_w", "flags", "residual")
        if version == 2:
            need += ("row_len", "col_len")
        missing = [k for k in need if k not in data.files]
        if missing:
            raise FormatError(f"{path}: missing arrays {missing}")
        flags = torch.from_numpy(data["flags"].astype(np.uint8))
        try:
            m = cls(
                F=torch.from_numpy(data["F"]),
                rho=torch.from_numpy(data["rho"]),
                row_idx=torch.from_numpy(data["row_idx"].astype(np.int64)),
                row_w=torch.from_numpy(data["row_w"]),
                col_idx=torch.from_numpy(data["col_idx"].astype(np.int64)),
                col_w=torch.from_numpy(data["col_w"]),
                valid=flags == 0,
                flags=flags,
                residual=torch.from_numpy(data["residual"]),
                n_rows=int(header["n_rows"]),
                n_cols=int(header["n_cols"]),
                gamma=float(header.get("gamma", 2.2)),
                meta=dict(header.get("meta", {})),
                row_len=torch.from_numpy(data["row_len"].astype(np.int64))
                if version == 2
                else None,
                col_len=torch.from_numpy(data["col_len"].astype(np.int64))
                if version == 2
                else None,
            )
        except ShapeError as exc:
            raise FormatError(f"{path}: inconsistent arrays ({exc})") from None
        for name, idx, n in (("row_idx", m.row_idx, m.n_rows), ("col_idx", m.col_idx, m.n_cols)):
            if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= n):
                raise FormatError(f"{path}: {name} outside the monitor (0..{n - 1})")
        for name, idx, ln, n in (
            ("row_len", m.row_idx, m.row_len, m.n_rows),
            ("col_len", m.col_idx, m.col_len, m.n_cols),
        ):
            if ln is not None and ln.numel() and (int(ln.min()) < 1 or int((idx + ln).max()) > n):
                raise FormatError(
                    f"{path}: {name}: expected slots of >= 1 line inside the monitor "
                    f"(0..{n - 1}), found lengths {int(ln.min())}..{int(ln.max())}"
                )
        return m


# ---------------------------------------------------------------------------- extraction


def _frames_max(frames: torch.Tensor, chunk: int = 1 << 16) -> torch.Tensor:
    """``(M, H, W, C)`` -> ``(H, W, C)``: the largest value of each pixel-channel over the frames
    (float; an integer stack is converted chunk by chunk)."""
    m = frames.shape[0]
    flat = frames.reshape(m, -1)
    if frames.is_floating_point():
        return flat.amax(0).reshape(frames.shape[1:])
    out = torch.cat(
        [
            to_unit_float_tensor(flat[:, a : a + chunk]).amax(0)
            for a in range(0, flat.shape[1], chunk)
        ]
    )
    return out.reshape(frames.shape[1:])


def _normalised(frames: torch.Tensor, black, rho_safe, ok, xi: float) -> torch.Tensor:
    """``(M, p)`` raw frames of a chunk -> ``(p, M)`` normalised ``z`` (0 where not ok)."""
    z = ((frames - black[None]) / rho_safe[None] - xi) / xi
    return torch.where(ok[None], z, torch.zeros_like(z)).T.contiguous()


def _atom_prefix(sol: LineSolution, atoms_t: torch.Tensor) -> torch.Tensor | None:
    """``(n + 1, M)`` float64 prefix sums over the lines of the atoms ``atoms_t (n, M)`` (a box
    of lines ``i .. i + L - 1`` sums to ``prefix[i + L] - prefix[i]``), or None when no slot of
    ``sol`` spans several lines (then nothing needs them)."""
    if sol.length is None or not bool((sol.length > 1).any()):
        return None
    return torch.cat([atoms_t.new_zeros(1, atoms_t.shape[1]), atoms_t.double().cumsum(0)])


def _predicted_light(
    sol: LineSolution,
    rows: torch.Tensor,
    atoms_t: torch.Tensor,
    xi: float,
    prefix: torch.Tensor | None = None,
):
    """``xi (1 + (A w)(t))`` at the captured frames for the pixel-channels ``rows``: ``(n, M)``
    (a slot of several lines contributes the mean of its lines' atoms; only the pixel-channels
    with such a slot take that path). ``prefix``: :func:`_atom_prefix` of ``sol`` and
    ``atoms_t``, made once by a caller that asks for many chunks of rows (else made here when
    needed)."""
    idx, w = sol.index[rows], sol.weight[rows]
    acc = torch.zeros(rows.numel(), atoms_t.shape[1], dtype=atoms_t.dtype, device=atoms_t.device)
    wide = None
    if sol.length is not None:
        wide = torch.nonzero((sol.length[rows] > 1).any(-1)).flatten()
    narrow = (
        torch.arange(rows.numel(), device=rows.device)
        if wide is None or wide.numel() == 0
        else torch.nonzero((sol.length[rows] <= 1).all(-1)).flatten()
    )
    for k in range(idx.shape[1]):
        acc[narrow] += w[narrow, k : k + 1].to(acc.dtype) * atoms_t[idx[narrow, k]]
    if wide is not None and wide.numel():
        if prefix is None:
            prefix = _atom_prefix(sol, atoms_t)
        iw, ww, ln = idx[wide], w[wide], sol.length[rows][wide]
        part = torch.zeros(wide.numel(), atoms_t.shape[1], dtype=torch.float64, device=acc.device)
        for k in range(idx.shape[1]):
            box = (prefix[iw[:, k] + ln[:, k]] - prefix[iw[:, k]]) / ln[:, k, None].double()
            part += ww[:, k : k + 1].double() * box
        acc[wide] = part.to(acc.dtype)
    return xi * (1.0 + acc)


def refit_reference(
    black: torch.Tensor,
    white: torch.Tensor,
    row_frames: torch.Tensor,
    col_frames: torch.Tensor,
    plan: CapturePlan,
    row: LineSolution,
    col: LineSolution,
    use: torch.Tensor,
    chunk: int = 65536,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Re-estimate ``F`` and ``rho`` from every frame, given the solved transport.

    With the transport known, every photograph is linear in the two unknowns:
    ``C(t) = F + rho g(t)``, ``g = 0`` (black), ``1`` (white), ``xi (1 + (A w)(t))`` (coded
    frames). Their least-squares fit over all ``M`` frames has about ``1 / sqrt(M / 4)`` of the
    noise of the single black and white frames, which otherwise set the floor of the composite's
    accuracy. Only pixel-channels ``use`` are refitted (those whose sparse model explains the
    frames: elsewhere a wrong ``g`` would bias the fit); the others keep black / white - black.

    Args:
        black, white: ``(H, W, C)``; row_frames, col_frames: ``(M_axis, H, W, C)`` in Omega order.
        plan: the capture plan; row, col: the solutions of both axes over the ``H W C``
            pixel-channels; use: ``(H, W, C)`` bool.
        chunk: pixel-channels per step (bounded memory).

    Returns:
        ``F``, ``rho`` ``(H, W, C)``.
    """
    h, w, c = black.shape
    p = h * w * c
    F = black.reshape(p).clone()
    rho = (white - black).reshape(p).clone()
    sel = torch.nonzero(use.reshape(p)).flatten()
    if sel.numel() == 0:
        return F.reshape(h, w, c), rho.reshape(h, w, c)
    xi, dt = float(plan.xi), black.dtype
    at_r = plan.row.atoms(plan.omega_row.to(black.device), dt).T.contiguous()
    at_c = plan.col.atoms(plan.omega_col.to(black.device), dt).T.contiguous()
    fr = row_frames.reshape(row_frames.shape[0], p)  # float, or stored integers (_unit)
    fc = col_frames.reshape(col_frames.shape[0], p)
    bl, wh = black.reshape(p), white.reshape(p)
    n = 2.0 + fr.shape[0] + fc.shape[0]
    # the box sums' prefix tables, (lines + 1, M) each: made once, not per chunk
    pre_r, pre_c = _atom_prefix(row, at_r), _atom_prefix(col, at_c)
    for a in range(0, sel.numel(), chunk):
        rows = sel[a : a + chunk]
        gr = _predicted_light(row, rows, at_r, xi, pre_r)
        gc = _predicted_light(col, rows, at_c, xi, pre_c)
        cr, cc = to_unit_float_tensor(fr[:, rows]).T, to_unit_float_tensor(fc[:, rows]).T
        sg = 1.0 + gr.sum(1) + gc.sum(1)
        sgg = 1.0 + (gr * gr).sum(1) + (gc * gc).sum(1)
        sc = bl[rows] + wh[rows] + cr.sum(1) + cc.sum(1)
        sgc = wh[rows] + (gr * cr).sum(1) + (gc * cc).sum(1)
        det = n * sgg - sg * sg
        ok = det > 1e-9 * n * sgg
        r_new = (n * sgc - sg * sc) / torch.where(ok, det, torch.ones_like(det))
        f_new = (sc - r_new * sg) / n
        ok = ok & torch.isfinite(r_new) & torch.isfinite(f_new) & (r_new > 0)
        F[rows] = torch.where(ok, f_new, F[rows])
        rho[rows] = torch.where(ok, r_new, rho[rows])
    return F.reshape(h, w, c), rho.reshape(h, w, c)


def _check_frames(
    black: torch.Tensor,
    white: torch.Tensor,
    row_frames: torch.Tensor,
    col_frames: torch.Tensor,
    plan: CapturePlan,
) -> None:
    """Shapes, finiteness and frame counts of :func:`extract_matte_from_frames`' inputs."""
    dims = check_shape(black, "H W C", "black")
    check_shape(white, "H W C", "white", dims)
    check_shape(row_frames, "M H W C", "row_frames", dict(dims))
    check_shape(col_frames, "M H W C", "col_frames", dict(dims))
    for name, t in (("black", black), ("white", white)):
        check_finite(t, name)
    for name, t in (("row_frames", row_frames), ("col_frames", col_frames)):
        if not (t.is_floating_point() or t.dtype in STORED_MAX):
            raise ShapeError(
                f"{name}: expected float frames or stored uint8 / uint16 values, found {t.dtype}"
            )
    for name, frames, om in (
        ("row_frames", row_frames, plan.omega_row),
        ("col_frames", col_frames, plan.omega_col),
    ):
        if frames.shape[0] != om.numel():
            raise ShapeError(
                f"{name}: expected {om.numel()} frames (the plan's Omega), found {frames.shape[0]}"
            )


def _solver_kwargs(cfg: MattingConfig) -> dict:
    """The keyword arguments of ``cfg.solver`` taken from the settings."""
    kw = dict(width=cfg.width, groups=cfg.groups, top_k=cfg.top_k, min_mass=cfg.min_mass)
    if cfg.solver != "dft":
        kw["accept"] = cfg.accept
        kw["max_width"] = cfg.max_width
        kw["slots"] = cfg.slots
    if cfg.solver in ("cs", "greedy"):
        kw.update(
            spread=cfg.spread, spread_iters=cfg.spread_iters, spread_smooth=cfg.spread_smooth,
            spread_share=cfg.spread_share, spread_init=cfg.spread_init,
        )  # fmt: skip
    if cfg.solver == "fista":
        kw.update(lam=cfg.lam, iters=cfg.iters)
    return kw


def _solve_axis(
    axis: str,
    frames: torch.Tensor,
    plan: CapturePlan,
    cfg: MattingConfig,
    black: torch.Tensor,
    rho_safe: torch.Tensor,
    dark: torch.Tensor,
    progress=None,
) -> LineSolution:
    """The line transport of one axis for every pixel-channel, chunk by chunk.

    Args:
        axis: ``"row"`` or ``"col"``; frames: ``(M, H, W, C)`` in the plan's Omega order.
        black, rho_safe: ``(H, W, C)``; dark: ``(H, W, C)`` bool (normalised to 0).

    Returns:
        :class:`LineSolution` over the ``H W C`` pixel-channels.
    """
    p = black.numel()
    code, om = plan.code(axis), plan.omega(axis).to(black.device)
    flat = frames.reshape(frames.shape[0], p)
    if cfg.solver == "dft":
        if om.numel() != code.period or not bool(
            (om.sort().values == torch.arange(code.period, device=om.device)).all()
        ):
            raise FormatError(
                f"solver dft: expected every frame of the {axis} period (N={code.period}), "
                f"found {om.numel()}; use --solver cs for a compressive capture"
            )
        order = torch.argsort(om)  # the frames in period order, taken chunk by chunk
    else:
        order = None
    kw = dict(_solver_kwargs(cfg), chunk=None)
    xi = float(plan.xi)
    bl, rs, ok = black.reshape(-1), rho_safe.reshape(-1), (~dark).reshape(-1)
    parts = []
    c = int(black.shape[-1])
    step = max(c, int(cfg.chunk) // c * c)  # whole pixels per chunk (the channels share a fit)
    for a in range(0, p, step):
        b = min(p, a + step)
        part = flat[:, a:b] if order is None else flat[order, a:b]
        z = _normalised(to_unit_float_tensor(part), bl[a:b], rs[a:b], ok[a:b], xi)
        if cfg.solver in ("cs", "greedy"):
            scale = torch.where(ok[a:b], rs[a:b], torch.zeros_like(rs[a:b]))
            sol = solve_greedy(z, code, om, scale=scale, channels=c, **kw)
        elif cfg.solver == "fista":
            sol = solve_fista(z, code, om, **kw)
        else:
            sol = solve_dft(z, code, **kw)
        parts.append(sol)
        if progress is not None:
            progress.update(b - a)
    return LineSolution.cat(parts)


def _flag_pixels(
    r_row: LineSolution,
    r_col: LineSolution,
    dark: torch.Tensor,
    sat: torch.Tensor,
    rho_safe: torch.Tensor,
    xi: float,
    cfg: MattingConfig,
    windowed: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, float, float]:
    """Residual ``(H, W, C)`` in camera units, the ``FLAG_*`` mask ``(H, W, C)`` uint8, the
    median residual of the good pixel-channels and the residual limit. ``windowed``: of the
    windowed fit before the spread-light pass (``LineSolution.window_residual``, where set)."""
    h, w, c = dark.shape

    def res_of(sol: LineSolution) -> torch.Tensor:
        if windowed and sol.window_residual is not None:
            return sol.window_residual
        return sol.residual

    # residual in camera units: z is in units of xi * rho
    res_z = ((res_of(r_row) ** 2 + res_of(r_col) ** 2) / 2).sqrt().reshape(h, w, c)
    residual = torch.where(dark, torch.zeros_like(res_z), res_z * xi * rho_safe)
    empty = ((r_row.weight.sum(-1) <= 0) | (r_col.weight.sum(-1) <= 0)).reshape(h, w, c) & ~dark
    good = ~dark & ~sat & ~empty
    med = float(residual[good].median()) if bool(good.any()) else 0.0
    limit = max(float(cfg.residual_floor), float(cfg.residual_factor) * med)
    flags = (
        dark.to(torch.uint8) * FLAG_DARK
        + sat.to(torch.uint8) * FLAG_SATURATED
        + ((residual > limit) & ~dark).to(torch.uint8) * FLAG_RESIDUAL
        + empty.to(torch.uint8) * FLAG_EMPTY
    )
    return residual, flags, med, limit


def extract_matte_from_frames(
    black: torch.Tensor,
    white: torch.Tensor,
    row_frames: torch.Tensor,
    col_frames: torch.Tensor,
    plan: CapturePlan,
    config: MattingConfig | None = None,
    *,
    gamma: float = 2.2,
    progress=None,
) -> Matte:
    """Solve a matte from frames already sorted by kind.

    Args:
        black, white: ``(H, W, C)`` linear frames under the all-black / all-white monitor.
        row_frames: ``(M_row, H, W, C)`` frames of ``plan.omega_row`` in that order.
        col_frames: ``(M_col, H, W, C)`` frames of ``plan.omega_col`` in that order. Float,
            or the stored values of 8- / 16-bit images as uint8 / uint16 (value / 255 or
            / 65535; converted chunk by chunk, so the stack takes a quarter or half of the
            float32 memory; the matte is the same as from the float32 frames).
        plan: the :class:`CapturePlan`.
        config: the solver, its group windows, the dark / saturation / residual flags, the
            reference refit and the chunk size (:class:`MattingConfig`; default its defaults).
            With ``refit`` F and rho are re-estimated from all frames (:func:`refit_reference`)
            where the pixel-channel is valid and its residual is at most ``refit_gate`` times
            the median; elsewhere they are the black frame and white minus black.
        gamma: the monitor gamma stored in the matte (for :meth:`Matte.composite`).
        progress: a tqdm-like object with ``update(n)`` (counts pixel-channels of both axes).

    Returns:
        :class:`Matte` (never NaN: dark and failed pixels get zero weights and a flag).
    """
    cfg = MattingConfig() if config is None else config
    if not isinstance(cfg, MattingConfig):
        raise TypeError(f"config: expected a MattingConfig, found {type(cfg).__name__}")
    _check_frames(black, white, row_frames, col_frames, plan)
    h, w, c = black.shape
    t0 = time.perf_counter()
    rho = white - black
    dark = rho < cfg.dark_threshold
    rho_safe = torch.where(dark, torch.ones_like(rho), rho)
    sat = white >= cfg.saturation
    for frames in (row_frames, col_frames):
        sat = sat | (_frames_max(frames) >= cfg.saturation)
    xi = float(plan.xi)
    r_row = _solve_axis("row", row_frames, plan, cfg, black, rho_safe, dark, progress)
    r_col = _solve_axis("col", col_frames, plan, cfg, black, rho_safe, dark, progress)
    residual, fit_flags, med, _ = _flag_pixels(r_row, r_col, dark, sat, rho_safe, xi, cfg)
    # the stored flags judge the windowed fit (a few windows of adjacent lines: one chief ray's
    # footprint), so a pixel whose light the spread-light pass had to spread over tens of lines
    # stays flagged residual: it composites from that fit, but its screen point is the centroid
    # of a wide footprint, not where one ray meets the monitor (docs/matting.md)
    _, flags, _, limit = _flag_pixels(r_row, r_col, dark, sat, rho_safe, xi, cfg, windowed=True)
    n_spread = 0
    if r_row.window_residual is not None and r_col.window_residual is not None:
        n_spread = int(
            (
                (r_row.window_residual != r_row.residual)
                | (r_col.window_residual != r_col.residual)
            ).sum()
        )
    F_out, rho_out = black, rho
    n_refit = 0
    if cfg.refit:
        # where the final fit (the spread one included) explains the frames
        use = (fit_flags == 0) & (residual <= float(cfg.refit_gate) * med)
        n_refit = int(use.sum())
        F_out, rho_out = refit_reference(
            black, white, row_frames, col_frames, plan, r_row, r_col, use
        )
    meta = {
        "solver": cfg.solver,
        "n_images": int(
            2 + len(plan.gray_levels) + plan.omega_row.numel() + plan.omega_col.numel()
        ),
        "seed": plan.seed,
        "width": int(cfg.width),
        "groups": int(cfg.groups),
        "max_width": int(cfg.max_width),
        "slots": int(cfg.slots),
        "residual_limit": limit,
        "spread": float(cfg.spread),
        "spread_refit": n_spread,
        "reference_refit": int(n_refit),
        "solve_seconds": time.perf_counter() - t0,
    }
    k = r_row.index.shape[1]

    def lens(sol):
        if sol.length is None or not bool((sol.length > 1).any()):
            return None
        return sol.length.reshape(h, w, c, k)

    row_len, col_len = lens(r_row), lens(r_col)
    if (row_len is None) != (col_len is None):  # both or neither (one wide axis is enough)
        row_len = (
            row_len if row_len is not None else torch.ones_like(r_row.index).reshape(h, w, c, k)
        )
        col_len = (
            col_len if col_len is not None else torch.ones_like(r_col.index).reshape(h, w, c, k)
        )
    return Matte(
        F=F_out,
        rho=torch.where(dark, rho.clamp_min(0), rho_out),
        row_idx=r_row.index.reshape(h, w, c, k),
        row_w=r_row.weight.reshape(h, w, c, k),
        col_idx=r_col.index.reshape(h, w, c, k),
        col_w=r_col.weight.reshape(h, w, c, k),
        valid=flags == 0,
        flags=flags,
        residual=residual,
        n_rows=plan.n_rows,
        n_cols=plan.n_cols,
        gamma=float(gamma),
        meta=meta,
        row_len=row_len,
        col_len=col_len,
    )


def estimate_gamma(
    black: torch.Tensor, white: torch.Tensor, grays: torch.Tensor, levels: list[float]
) -> float:
    """Monitor gamma from grey-ramp frames: median over bright pixels of
    ``log((C_g - F) / (C_w - F)) / log(level)``.

    Args:
        black, white: ``(H, W, C)``; grays: ``(G, H, W, C)``; levels: the G display values.
    """
    dims = check_shape(black, "H W C", "black")
    check_shape(grays, "G H W C", "grays", dict(dims))
    rho = white - black
    ok = rho > 0.2
    ests = []
    for g, lvl in zip(grays, levels):
        if not 0.0 < lvl < 1.0:
            continue
        ratio = ((g - black) / rho.clamp_min(1e-6))[ok]
        ratio = ratio[ratio > 0.01]
        if ratio.numel():
            ests.append(torch.log(ratio).median() / math.log(lvl))
    if not ests:
        raise FormatError("estimate_gamma: no usable grey frames (levels in (0, 1) and lit pixels)")
    return float(torch.stack(ests).median())


# ---------------------------------------------------------------------------- from a capture
def _frame_label(pattern: dict) -> str:
    kind = pattern.get("kind")
    if kind in ("row", "col"):
        return f"{kind} t={pattern.get('t')}"
    if kind == "gray":
        return f"gray level={pattern.get('level')}"
    return str(kind)


_PATTERN_FIELDS = {  # kind -> (field, type) of a plan frame's pattern
    "black": None,
    "white": None,
    "gray": ("level", float),
    "row": ("t", int),
    "col": ("t", int),
}


def _pattern_key(pat: dict, where: str) -> tuple:
    """``(kind, t | level | 0)`` of a frame's pattern, its fields checked by the settings layer
    (a typo'd field is named here, not reported later as a missing frame)."""
    kind = pat.get("kind")
    if kind not in _PATTERN_FIELDS:
        raise FormatError(
            f"{where}: unknown pattern kind {kind!r} (expected black, white, gray, row or col)"
        )
    where = f"{where}: pattern"
    spec = _PATTERN_FIELDS[kind]
    check_keys(pat, ("kind",) if spec is None else ("kind", spec[0]), where)
    if spec is None:
        return (kind, 0)
    name, tp = spec
    if name not in pat:
        raise FormatError(f"{where}: field '{name}': missing (required for kind {kind!r})")
    return (kind, convert(pat[name], tp, where, name))


def first_view(manifest) -> dict:
    """The view of a capture's first frame: ``{"camera", "monitor_position",
    "turntable_angle"}`` (what :func:`extract_matte` solves when no view is named).

    Raises:
        FormatError: the capture has no frames.
    """
    if not manifest.frames:
        raise FormatError("capture.json: expected frames, found none")
    f0 = manifest.frames[0]
    return {
        "camera": f0.camera,
        "monitor_position": f0.monitor_position,
        "turntable_angle": f0.turntable_angle,
    }


def sort_capture_frames(manifest, plan: CapturePlan, view: dict | None = None) -> dict:
    """Map the plan's frames onto a manifest's frame records.

    Args:
        manifest: a ``CaptureManifest``.
        plan: the plan parsed from ``manifest.patterns``.
        view: ``{"camera", "monitor_position", "turntable_angle"}`` to select (default: the view
            of the first frame).

    Returns:
        ``{"black": pos, "white": pos, "gray": [pos...], "row": [pos...] (omega_row order),
        "col": [pos...]}`` positions into ``manifest.frames``.

    Raises:
        FormatError: naming missing frames (expected by the plan) and extra frames (not in it).
    """
    frames = manifest.frames
    if not frames:
        raise FormatError("capture.json: expected frames, found none")
    if view is None:
        view = first_view(manifest)
    sel = [
        i
        for i, f in enumerate(frames)
        if f.camera == view["camera"]
        and f.monitor_position == view["monitor_position"]
        and abs(f.turntable_angle - view["turntable_angle"]) < 1e-9
    ]
    found: dict[tuple, int] = {}
    extra: list[str] = []
    for i in sel:
        f = frames[i]
        pat = f.pattern or {}
        key = _pattern_key(pat, f"capture.json: frame {f.index} ({f.file})")
        if key in found:
            extra.append(
                f"frame {f.index} ({_frame_label(pat)}, repeats frame {frames[found[key]].index})"
            )
            continue
        found[key] = i
    want = [("black", 0), ("white", 0)]
    want += [("gray", float(v)) for v in plan.gray_levels]
    want += [("row", int(t)) for t in plan.omega_row.tolist()]
    want += [("col", int(t)) for t in plan.omega_col.tolist()]
    wanted = set(want)
    for key, i in found.items():
        if key not in wanted:
            f = frames[i]
            extra.append(f"frame {f.index} ({_frame_label(f.pattern)}, not in the plan)")
    missing = [k for k in want if k not in found]
    if missing:
        names = ", ".join(
            f"{k[0]}"
            if k[0] in ("black", "white")
            else f"{k[0]} {'t' if k[0] != 'gray' else 'level'}={k[1]}"
            for k in missing[:6]
        )
        more = f" and {len(missing) - 6} more" if len(missing) > 6 else ""
        raise FormatError(
            f"capture.json: {len(missing)} frames of the plan are missing: {names}{more}"
        )
    if extra:
        more = f" and {len(extra) - 4} more" if len(extra) > 4 else ""
        raise FormatError(f"capture.json: {len(extra)} extra frames: {'; '.join(extra[:4])}{more}")
    return {
        "black": found[("black", 0)],
        "white": found[("white", 0)],
        "gray": [found[("gray", float(v))] for v in plan.gray_levels],
        "row": [found[("row", int(t))] for t in plan.omega_row.tolist()],
        "col": [found[("col", int(t))] for t in plan.omega_col.tolist()],
    }


class _MixedStorage(Exception):
    """A frame of the stack is stored in another type than the first one (internal)."""


def _load_stack(cap, positions: list[int], like: torch.Tensor) -> torch.Tensor:
    """Frames at ``positions`` read straight into one preallocated ``(T, H, W, C)`` tensor (no
    list-then-stack copy: peak memory is the stack itself), decoded by a small thread pool (the
    image decoder releases the GIL). 8- and 16-bit images keep their stored uint8 / uint16
    values (a quarter or half of the float32 memory; :func:`extract_matte_from_frames` converts
    them chunk by chunk); a stack whose files are stored in different types is float32."""
    if not positions:
        return torch.empty((0, *like.shape), dtype=like.dtype)
    first = cap.frame(positions[0], stored=True)
    try:
        return _fill_stack(cap, positions, like, first, stored=True)
    except _MixedStorage:
        return _fill_stack(cap, positions, like, None, stored=False)


def _fill_stack(cap, positions, like, first, stored: bool) -> torch.Tensor:
    """:func:`_load_stack`'s reading, in ``first``'s type (the frame at ``positions[0]``,
    already read) or, without it, float32."""
    from concurrent.futures import ThreadPoolExecutor

    dtype = like.dtype if first is None else first.dtype
    out = torch.empty((len(positions), *like.shape), dtype=dtype)

    def one(j: int) -> None:
        img = first if j == 0 and first is not None else cap.frame(positions[j], stored=stored)
        if img.shape != like.shape:
            raise FormatError(
                f"capture {cap.root}: frame {cap.manifest.frames[positions[j]].index} has shape "
                f"{tuple(img.shape)}, expected {tuple(like.shape)} like the black frame"
            )
        if img.dtype != dtype:
            raise _MixedStorage
        out[j] = img

    workers = max(1, min(4, torch.get_num_threads()))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(one, range(len(positions))))
    return out


def extract_matte(
    capture,
    config: MattingConfig | None = None,
    *,
    view: dict | None = None,
    progress=None,
) -> Matte:
    """Solve the matte of a capture folder (or an open ``Capture``).

    Reads the plan from ``capture.json`` (``patterns``), checks the frames against it (missing and
    extra frames are named), loads the frames and calls :func:`extract_matte_from_frames`.

    Args:
        capture: a path or a ``torchrecon.capture.format.Capture``.
        config: the :class:`MattingConfig` (default its defaults).
        view: which camera / monitor position / turntable angle (default: the first frame's);
            recorded in ``meta["view"]`` (with the angle in degrees too).
        progress: a tqdm-like object (``update(n)``, ``total`` settable) or None.

    Returns:
        :class:`Matte` (``meta`` gains ``load_seconds`` and the estimated gamma if grey frames exist).
    """
    from torchrecon.capture.format import Capture

    cap = capture if isinstance(capture, Capture) else Capture.open(capture)
    man = cap.manifest
    if man.patterns is None:
        raise FormatError(
            f"{cap.root}/capture.json: expected a 'patterns' field (the capture plan), found none"
        )
    plan = CapturePlan.from_json(man.patterns, where=f"{cap.root}/capture.json: patterns")
    view = view if view is not None else first_view(man)  # recorded in the matte
    pos = sort_capture_frames(man, plan, view)
    t0 = time.perf_counter()
    black, white = cap.frame(pos["black"]), cap.frame(pos["white"])
    row = _load_stack(cap, pos["row"], black)
    col = _load_stack(cap, pos["col"], black)
    load_s = time.perf_counter() - t0
    gamma = man.monitor.gamma if man.monitor is not None else 2.2
    meta_extra = {
        "load_seconds": load_s,
        "capture": str(cap.root),
        "view": dict(view, turntable_angle_deg=math.degrees(view["turntable_angle"])),
    }
    if pos["gray"]:
        grays = cap.frames(pos["gray"])
        meta_extra["gamma_estimated"] = estimate_gamma(black, white, grays, plan.gray_levels)
    if progress is not None:
        progress.total = 2 * black.numel()
    m = extract_matte_from_frames(
        black, white, row, col, plan, config, gamma=gamma, progress=progress
    )
    m.meta.update(meta_extra)
    return m


__all__ = [
    "Matte",
    "MATTE_FORMAT",
    "MATTE_VERSION",
    "FLAG_DARK",
    "FLAG_SATURATED",
    "FLAG_RESIDUAL",
    "FLAG_EMPTY",
    "SOLVER_NAMES",
    "MattingConfig",
    "extract_matte",
    "extract_matte_from_frames",
    "refit_reference",
    "estimate_gamma",
    "sort_capture_frames",
]
