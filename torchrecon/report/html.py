"""A self-contained HTML run report: one HTML file plus an assets folder next to it.

The report opens offline from the file system (``file://``): images are PNG files, the 3D
viewer is three.js (vendored in ``torchrecon/report/vendor``, classic scripts since browsers
refuse ES modules from ``file://``), and point clouds and meshes travel as small scripts that
fill ``window.TR_DATA`` (a ``fetch`` of JSON is refused from ``file://`` too). Tables are
HTML, with a JSON copy in the assets folder for programs.

    rep = Report("torchrecon demo")
    sec = rep.section("Matting", "what it shows")
    sec.image("rho", rho_rgb8, "rho: the light the object passes")
    sec.table("metrics", [{"figure": "PSNR", "value": 36.1}])
    sec.points("surface", xyz, rgb)
    rep.write(out / "report.html", settings={...})

Writing is all or nothing: the assets go to a temporary folder renamed into place, and the HTML
is written last, atomically.
"""

from __future__ import annotations

import html
import json
import math
import os
import platform
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrecon.errors import ShapeError
from torchrecon.fileio import atomic_write_bytes, atomic_write_text
from torchrecon.report.images import to_rgb8

VENDOR = Path(__file__).resolve().parent / "vendor"
VENDOR_FILES = ("three.min.js", "OrbitControls.js", "three.LICENSE")
MAX_POINTS = 60000  # per 3D item: keeps the quick demo's report small


@dataclass
class _Item:
    kind: str  # image | table | points | mesh | text | pending
    name: str
    caption: str = ""
    payload: Any = None


@dataclass
class Section:
    """One section of the report; add items in the order they should appear."""

    title: str
    intro: str = ""
    items: list[_Item] = field(default_factory=list)

    def image(self, name: str, image: torch.Tensor | np.ndarray, caption: str = "") -> None:
        """An image ``(H, W)``/``(H, W, 3)`` (floats in [0, 1] or ``uint8``), saved as PNG."""
        self.items.append(_Item("image", name, caption, to_rgb8(image)))

    def plot(
        self,
        name: str,
        series: dict[str, tuple[list[float], list[float]]],
        xlabel: str,
        ylabel: str,
        caption: str = "",
        logy: bool = False,
    ) -> None:
        """A line plot of ``{label: (x, y)}`` (matplotlib, saved as PNG)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(4.8, 3.0), dpi=90)
        for label, (x, y) in series.items():
            ax.plot(x, y, marker="o" if len(x) < 30 else None, ms=3, label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        if logy:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if len(series) > 1:
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.canvas.draw()
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        plt.close(fig)
        self.items.append(_Item("image", name, caption, rgb))

    def table(self, name: str, rows: list[dict[str, Any]], caption: str = "") -> None:
        """A table: one dict per row, the keys of the first row are the columns."""
        self.items.append(_Item("table", name, caption, [dict(r) for r in rows]))

    def text(self, text: str) -> None:
        """A paragraph (plain text)."""
        self.items.append(_Item("text", "", "", text))

    def pending(self, what: str) -> None:
        """A marked place for a stage that is not built yet."""
        self.items.append(_Item("pending", "", "", what))

    def points(
        self,
        name: str,
        points: torch.Tensor | np.ndarray,
        colors: torch.Tensor | np.ndarray | None = None,
        caption: str = "",
        camera_frame: bool = False,
    ) -> None:
        """A point cloud ``(N, 3)`` with optional colours ``(N, 3)`` in [0, 1] in the 3D viewer
        (at most :data:`MAX_POINTS`, an even subsample beyond). ``camera_frame``: the points are
        in a camera frame (x right, y down, z forward), else in the world frame (z up)."""
        p = _np(points).reshape(-1, 3).astype(np.float64)
        c = None if colors is None else _np(colors).reshape(-1, 3).astype(np.float64)
        if c is not None and c.shape[0] != p.shape[0]:
            raise ShapeError(
                f"report points {name}: expected one colour per point, found {c.shape[0]} "
                f"colours for {p.shape[0]} points"
            )
        keep = np.isfinite(p).all(-1)
        p = p[keep]
        c = None if c is None else c[keep]
        if p.shape[0] > MAX_POINTS:
            idx = np.linspace(0, p.shape[0] - 1, MAX_POINTS).round().astype(np.int64)
            p, c = p[idx], None if c is None else c[idx]
        self.items.append(_Item("points", name, caption, {"p": p, "c": c, "cam": camera_frame}))

    def mesh(
        self,
        name: str,
        vertices: torch.Tensor | np.ndarray,
        faces: torch.Tensor | np.ndarray,
        caption: str = "",
        camera_frame: bool = False,
    ) -> None:
        """A triangle mesh ``(V, 3)`` vertices, ``(F, 3)`` faces in the 3D viewer (normal-shaded);
        ``camera_frame`` as in :meth:`points`."""
        v = _np(vertices).reshape(-1, 3).astype(np.float64)
        f = _np(faces).reshape(-1, 3).astype(np.int64)
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise ShapeError(f"report mesh {name}: face index outside 0..{v.shape[0] - 1}")
        self.items.append(_Item("mesh", name, caption, {"v": v, "f": f, "cam": camera_frame}))


def _png(rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ShapeError(f"report: OpenCV could not encode an image of shape {rgb.shape}")
    return buf.tobytes()


def _np(x: torch.Tensor | np.ndarray) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def grid_mesh(
    points: torch.Tensor | np.ndarray, valid: torch.Tensor | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh of an ``(H, W, 3)`` grid of points: two triangles per 2 x 2 block of
    valid pixels. Returns ``(V, 3)`` vertices (the valid points) and ``(F, 3)`` faces."""
    p = _np(points).astype(np.float64)
    ok = _np(valid).astype(bool) & np.isfinite(p).all(-1)
    if p.ndim != 3 or p.shape[-1] != 3 or ok.shape != p.shape[:2]:
        raise ShapeError(f"grid_mesh: expected (H, W, 3) and (H, W), found {p.shape}, {ok.shape}")
    index = np.full(ok.shape, -1, np.int64)
    index[ok] = np.arange(int(ok.sum()))
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    quad = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    f = np.concatenate(
        [np.stack([a[quad], c[quad], b[quad]], -1), np.stack([b[quad], c[quad], d[quad]], -1)]
    )
    return p[ok], f


def versions() -> dict[str, str]:
    """The versions a report records: torchrecon, torch, Python, the platform."""
    import torchrecon

    return {
        "torchrecon": getattr(torchrecon, "__version__", "unknown"),
        "torch": torch.__version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "threads": str(torch.get_num_threads()),
    }


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.4g}"
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, default=str)
    return str(v)


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.generic,)):
        return v.item()
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


_CSS = """
body{font-family:system-ui,sans-serif;margin:0;background:#f6f6f4;color:#222}
header{background:#20252b;color:#eee;padding:14px 24px}
header h1{margin:0;font-size:20px} header p{margin:4px 0 0;font-size:13px;color:#bbb}
nav{padding:6px 24px;background:#e8e8e4;font-size:13px} nav a{margin-right:14px}
section{background:#fff;margin:16px 24px;padding:12px 18px;border-radius:6px;
 box-shadow:0 1px 3px #0002}
h2{font-size:17px;margin:4px 0 8px} .intro{font-size:13px;color:#555;max-width:70em}
.items{display:flex;flex-wrap:wrap;gap:14px;align-items:flex-start}
figure{margin:0;max-width:100%} figure img{max-width:100%;image-rendering:pixelated;
 border:1px solid #ccc} figcaption{font-size:12px;color:#444;max-width:36em}
.wide{flex-basis:100%} canvas.viewer{width:480px;height:360px;border:1px solid #ccc;
 background:#1c1f24;display:block}
table{border-collapse:collapse;font-size:12px} td,th{border:1px solid #ccc;padding:3px 7px;
 text-align:left;vertical-align:top} th{background:#eee}
.pending{border:2px dashed #c90;padding:8px 12px;color:#850;background:#fff8e8}
pre{font-size:11px;background:#f2f2f2;padding:8px;overflow:auto;max-height:24em}
"""

# the viewer: one WebGL canvas per 3D item; reports what it drew on the page (data-drawn: the
# share of non-background pixels), and the images that loaded, for people and for tests
# first in <head>: counts every error (scripts, images that fail to load, console.error)
_JS_HEAD = r"""
window.TR_ERRORS = [];
window.addEventListener('error', function (e) {
  var t = e.target && e.target !== window ? (e.target.src || e.target.tagName) : '';
  window.TR_ERRORS.push(String(e.message || ('could not load ' + t)));
}, true);
(function () {
  var ce = console.error;
  console.error = function () {
    window.TR_ERRORS.push(Array.prototype.join.call(arguments, ' '));
    return ce.apply(console, arguments);
  };
})();
"""

_JS = r"""
(function () {
  var errors = window.TR_ERRORS;
  function status() {
    var imgs = Array.prototype.slice.call(document.querySelectorAll('img'));
    var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
    document.body.setAttribute('data-images', ok + '/' + imgs.length);
    document.body.setAttribute('data-errors', String(errors.length));
    document.body.setAttribute('data-error-text', errors.join(' | ').slice(0, 2000));
  }
  function view(canvas, item) {
    var renderer = new THREE.WebGLRenderer({canvas: canvas, antialias: true,
                                            preserveDrawingBuffer: true});
    var w = canvas.clientWidth || 480, h = canvas.clientHeight || 360;
    renderer.setSize(w, h, false);
    renderer.setClearColor(0x1c1f24, 1);
    var scene = new THREE.Scene();
    var g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(item.p, 3));
    var obj;
    if (item.f) {
      g.setIndex(item.f);
      g.computeVertexNormals();
      obj = new THREE.Mesh(g, new THREE.MeshNormalMaterial({side: THREE.DoubleSide}));
    } else {
      var m = new THREE.PointsMaterial({size: item.size, vertexColors: !!item.c,
                                        color: item.c ? 0xffffff : 0x9fd3ff});
      if (item.c) g.setAttribute('color', new THREE.Float32BufferAttribute(item.c, 3));
      obj = new THREE.Points(g, m);
    }
    scene.add(obj);
    g.computeBoundingSphere();
    var s = g.boundingSphere, r = Math.max(s.radius, 1e-6);
    var cam = new THREE.PerspectiveCamera(40, w / h, r / 100, r * 100);
    cam.up.set(item.up[0], item.up[1], item.up[2]);
    cam.position.set(s.center.x + item.eye[0] * r, s.center.y + item.eye[1] * r,
                     s.center.z + item.eye[2] * r);
    var controls = new THREE.OrbitControls(cam, canvas);
    controls.target.copy(s.center);
    controls.update();
    function draw() { renderer.render(scene, cam); }
    controls.addEventListener('change', draw);
    draw();
    var gl = renderer.getContext();
    var px = new Uint8Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
    var n = 0;
    for (var i = 0; i < px.length; i += 4) {
      if (Math.abs(px[i] - 0x1c) + Math.abs(px[i + 1] - 0x1f) + Math.abs(px[i + 2] - 0x24) > 24) n++;
    }
    canvas.setAttribute('data-drawn', (n / (w * h)).toFixed(4));
  }
  window.addEventListener('load', function () {
    var cs = document.querySelectorAll('canvas.viewer');
    for (var k = 0; k < cs.length; k++) {
      try { view(cs[k], window.TR_DATA[cs[k].getAttribute('data-item')]); }
      catch (e) { console.error('viewer: ' + e); }
    }
    status();
  });
})();
"""


class Report:
    """An HTML report under construction: sections of images, plots, tables and 3D items."""

    def __init__(self, title: str, subtitle: str = "") -> None:
        self.title = title
        self.subtitle = subtitle
        self.sections: list[Section] = []

    def section(self, title: str, intro: str = "") -> Section:
        """Append a new section and return it."""
        s = Section(title, intro)
        self.sections.append(s)
        return s

    def write(
        self, path: str | os.PathLike, settings: dict[str, Any] | str | os.PathLike | None = None
    ) -> Path:
        """Write ``path`` (the HTML) and ``<stem>_assets/`` next to it; returns the HTML path.

        The settings (the resolved settings of the run: a mapping, or the path of the
        ``settings.json`` a command wrote) and :func:`versions` end the report.
        """
        if settings is not None and not isinstance(settings, dict):
            from torchrecon.fileio import read_json

            settings = read_json(settings, "settings file")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        assets = path.with_name(path.stem + "_assets")
        tmp = path.with_name(f".{path.stem}_assets.tmp{os.getpid()}")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        try:
            body = self._render(tmp, assets.name, settings or {})
            for f in VENDOR_FILES:
                shutil.copyfile(VENDOR / f, tmp / f)
            if assets.exists():
                shutil.rmtree(assets)
            tmp.rename(assets)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        atomic_write_text(path, body)
        return path

    def _render(self, tmp: Path, rel: str, settings: dict[str, Any]) -> str:
        used: set[str] = set()
        data_scripts: list[str] = []
        nav, parts = [], []

        def slug(name: str) -> str:
            base = "".join(ch if ch.isalnum() else "_" for ch in name.lower()).strip("_") or "item"
            s, k = base, 1
            while s in used:
                k += 1
                s = f"{base}_{k}"
            used.add(s)
            return s

        for si, sec in enumerate(self.sections):
            anchor = f"s{si}"
            nav.append(f'<a href="#{anchor}">{html.escape(sec.title)}</a>')
            out = [f'<section id="{anchor}"><h2>{html.escape(sec.title)}</h2>']
            if sec.intro:
                out.append(f'<p class="intro">{html.escape(sec.intro)}</p>')
            out.append('<div class="items">')
            for it in sec.items:
                cap = f"<figcaption>{html.escape(it.caption)}</figcaption>" if it.caption else ""
                if it.kind == "image":
                    s = slug(it.name)
                    atomic_write_bytes(tmp / f"{s}.png", _png(it.payload))
                    alt = html.escape(it.caption or it.name)
                    out.append(f'<figure><img src="{rel}/{s}.png" alt="{alt}">{cap}</figure>')
                elif it.kind == "table":
                    s = slug(it.name)
                    rows = it.payload
                    atomic_write_text(tmp / f"{s}.json", json.dumps(_jsonable(rows), indent=1))
                    cols = list(rows[0]) if rows else []
                    for r in rows[1:]:
                        cols += [k for k in r if k not in cols]
                    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in cols)
                    body = "".join(
                        "<tr>"
                        + "".join(f"<td>{html.escape(_fmt(r.get(c, '')))}</td>" for c in cols)
                        + "</tr>"
                        for r in rows
                    )
                    out.append(
                        f'<figure class="wide"><table data-table="{s}"><tr>{head}</tr>{body}'
                        f"</table>{cap}</figure>"
                    )
                elif it.kind in ("points", "mesh"):
                    s = slug(it.name)
                    out.append(self._viewer_item(tmp, rel, s, it, data_scripts, cap))
                elif it.kind == "text":
                    out.append(f'<p class="intro wide">{html.escape(it.payload)}</p>')
                elif it.kind == "pending":
                    out.append(
                        f'<div class="pending wide">Not built yet: {html.escape(it.payload)}</div>'
                    )
            out.append("</div></section>")
            parts.append("\n".join(out))

        ver = versions()
        atomic_write_text(tmp / "settings.json", json.dumps(_jsonable(settings), indent=1))
        vrows = "".join(
            f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in ver.items()
        )
        nav.append('<a href="#settings">settings and versions</a>')
        parts.append(
            '<section id="settings"><h2>Resolved settings and versions</h2>'
            f'<table data-table="versions">{vrows}</table>'
            f"<pre>{html.escape(json.dumps(_jsonable(settings), indent=1))}</pre></section>"
        )
        scripts = "".join(
            f'<script src="{rel}/{n}"></script>'
            for n in ("three.min.js", "OrbitControls.js", *data_scripts)
        )
        return (
            "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{html.escape(self.title)}</title><style>{_CSS}</style>"
            f"<script>{_JS_HEAD}</script></head><body>"
            f"<header><h1>{html.escape(self.title)}</h1><p>{html.escape(self.subtitle)}</p>"
            f"</header><nav>{''.join(nav)}</nav>\n" + "\n".join(parts) + "\n"
            f"<script>window.TR_DATA = {{}};</script>{scripts}<script>{_JS}</script>"
            "</body></html>\n"
        )

    @staticmethod
    def _viewer_item(tmp, rel, s, it, data_scripts, cap) -> str:
        d = it.payload
        pts = d["p"] if it.kind == "points" else d["v"]
        c = pts.mean(0) if len(pts) else np.zeros(3)
        rel_pts = (pts - c).astype(np.float32)  # centred: float32 keeps the detail
        item: dict[str, Any] = {
            "p": np.round(rel_pts, 5).reshape(-1).tolist(),
            "eye": [0.6, -0.8, -2.6] if d["cam"] else [0.0, -2.6, 1.2],
            "up": [0.0, -1.0, 0.0] if d["cam"] else [0.0, 0.0, 1.0],
        }
        if it.kind == "points":
            ext = float(np.ptp(rel_pts, 0).max()) if len(rel_pts) else 1.0
            item["size"] = max(ext / 150.0, 1e-6)
            if d["c"] is not None:
                item["c"] = np.round(np.clip(d["c"], 0, 1), 3).reshape(-1).tolist()
        else:
            item["f"] = d["f"].reshape(-1).tolist()
        js = f"window.TR_DATA[{json.dumps(s)}] = {json.dumps(item, separators=(',', ':'))};\n"
        atomic_write_text(tmp / f"{s}.js", js)
        data_scripts.append(f"{s}.js")
        return f'<figure><canvas class="viewer" data-item="{s}"></canvas>{cap}</figure>'
