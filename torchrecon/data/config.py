"""Settings of a randomised virtual-lab dataset (``torchrecon dataset make CONFIG``).

Every range ``(lo, hi)`` is sampled uniformly per sample from the sample's own generator
(:func:`torchrecon.data.generate.sample_seed`), so sample ``i`` depends only on the settings
and ``(seed, i)``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any, ClassVar

from torchrecon.config import Settings, setting
from torchrecon.errors import FormatError

#: shape families a dataset may draw from (see :mod:`torchrecon.data.shapes`)
FAMILIES = ("waves", "superquadric", "harmonic")

Range = tuple[float, float]


@dataclass
class DatasetConfig(Settings):
    """A randomised dataset of transparent objects seen by the two-view, two-monitor rig.

    Shapes: ``families`` (drawn with equal probability), base radius ``radius`` (metres),
    ``wave_amplitude``/``wave_frequency`` of the ``waves`` blobs, ``sq_exponent`` (the two
    superquadric exponents) and ``sq_aspect`` (semi-axes relative to the radius), the ``harmonic``
    blobs' ``harmonic_amplitude``, a random rotation, and a centre offset of up to
    ``center_jitter`` metres from the turntable axis. Material: ``ior``, ``absorption`` (1/m,
    gives the transmittance map). Rig jitter: ``camera_distance``, ``camera_elevation_deg``,
    ``monitor_distance``, ``monitor_shift``. Noise: ``noise_px`` (Gaussian, monitor pixels, per
    coordinate of every screen point).
    """

    settings_format: ClassVar[str | None] = "torchrecon.dataset_config"

    size: int = setting(128, "image width = height (pixels)", min=8, max=1024)
    shard_size: int = setting(16, "samples per shard file", min=1, max=100000)
    seed: int = setting(0, "dataset seed: sample i depends only on (seed, i)", min=0)
    families: tuple[str, ...] = setting(("waves", "superquadric"), "shape families to draw from")
    radius: Range = setting((0.03, 0.045), "base radius of the object (m)", gt=0)
    wave_amplitude: Range = setting((0.05, 0.25), "relative amplitude of the waves", min=0, lt=0.6)
    wave_frequency: Range = setting((1.5, 3.5), "angular frequency of the waves", gt=0)
    sq_exponent: Range = setting((0.6, 1.4), "superquadric exponents e1, e2", min=0.3, max=2.5)
    sq_aspect: Range = setting((0.6, 1.0), "superquadric semi-axes / radius", gt=0, max=1.0)
    harmonic_amplitude: Range = setting((0.05, 0.15), "relative amplitude", min=0, lt=0.3)
    center_jitter: float = setting(0.005, "largest offset of the centre from the axis (m)", min=0)
    ior: Range = setting((1.4, 1.7), "refractive index", gt=1.0, lt=3.0)
    absorption: Range = setting((0.0, 20.0), "absorption coefficient (1/m)", min=0)
    camera_distance: Range = setting((0.55, 0.65), "camera to turntable axis (m)", gt=0)
    camera_elevation_deg: Range = setting((-5.0, 5.0), "camera elevation (deg)", min=-30, max=30)
    monitor_distance: Range = setting((0.17, 0.23), "axis to the nearer monitor (m)", gt=0)
    monitor_shift: Range = setting((0.08, 0.12), "near to far monitor position (m)", gt=0)
    fov_x: float = setting(0.24, "horizontal field of view (rad)", gt=0, lt=3.0)
    monitor_pixels: int = setting(512, "monitor rows = columns", min=16)
    monitor_size_m: float = setting(0.4, "monitor width = height (m)", gt=0)
    noise_px: Range = setting((0.0, 1.0), "screen-point noise (monitor px, std)", min=0)
    n_march: int = setting(32, "ray-marching steps of the tracer", min=8, max=512)

    def validate(self) -> None:
        for name in (
            "radius", "wave_amplitude", "wave_frequency", "sq_exponent", "sq_aspect",
            "harmonic_amplitude", "ior", "absorption", "camera_distance",
            "camera_elevation_deg", "monitor_distance", "monitor_shift", "noise_px",
        ):  # fmt: skip
            lo, hi = getattr(self, name)
            if lo > hi:
                raise FormatError(f"field '{name}': expected lo <= hi, found {[lo, hi]}")
        if not self.families:
            raise FormatError("field 'families': expected at least one family, found none")
        bad = [f for f in self.families if f not in FAMILIES]
        if bad:
            raise FormatError(
                f"field 'families': expected names from {list(FAMILIES)}, found {bad[0]!r}"
            )

    def fingerprint(self) -> str:
        """A short hash of every setting that changes the samples (not ``shard_size``): two
        configs with the same fingerprint give the same sample ``i``."""
        d: dict[str, Any] = self.to_dict()
        d.pop("shard_size")
        text = json.dumps(d, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


__all__ = ["DatasetConfig", "FAMILIES"]
