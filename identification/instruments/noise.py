"""Per-measurement noise models: how much each reading is trusted, as a whitening.

A laser tracker measures a range along its beam (an interferometer or absolute distance
meter: ``radial_mm``, the same at any range) and two angles (encoders: ``angular_urad``,
so the transverse noise grows with range, rho x angular). At 3 m with 5 urad that is
0.015 mm across the beam against 0.01 mm along it. The covariance of a point p in the
tracker's frame (its origin at the tracker) is

    C(p) = radial^2 u u^T + (rho angular)^2 (I - u u^T),   u = p / rho, rho = |p|,

and the whitening W = C^(-1/2) = u u^T / radial + (I - u u^T) / (rho angular), so that
W r ~ N(0, s^2 I) with s = 1 when the stated noise is right. The fit, its Cramer-Rao
covariance and the robust fit's distances all use the same W (each reading judged in
multiples of its own noise).

Configured on the command line as ``--noise-model tracker:radial_mm=0.01,angular_urad=5``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import ParameterError

from .base import MeasurementModel, MeasurementOptions

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..kinematic_errors import ErrorModel

__all__ = ["TrackerNoise", "TrackerWeighted", "parse_noise_model"]

Array = NDArray[np.float64]


TRACKER_NOISE_RANGES = {"radial_mm": (1e-4, 100.0), "angular_urad": (1e-2, 1e5)}
"""The stated noise a tracker model may have: outside, the weights of the fit are absurd
(a 1e-300 noise gave LAPACK errors, a 1e308 one a fit with no weight at all)."""


@dataclass(frozen=True)
class TrackerNoise:
    """A laser tracker's noise: ``radial_mm`` along the beam, ``angular_urad`` per angle."""

    radial_mm: float = 0.01
    angular_urad: float = 5.0

    def __post_init__(self) -> None:
        for name, (low, high) in TRACKER_NOISE_RANGES.items():
            value = getattr(self, name)
            if not low <= value <= high:  # NaN fails too
                raise ParameterError(f"the tracker noise model's {name} must be a positive number "
                                     f"between {low:g} and {high:g}, got {value:.4g}: no tracker is that "
                                     "precise or that noisy")

    def covariance(self, points_mm: Array) -> Array:
        """(N, 3, 3) covariance of the readings at ``points_mm`` (tracker frame), mm^2."""
        rho = np.linalg.norm(points_mm, axis=1)
        u = points_mm / rho[:, None]
        along = np.einsum("ni,nj->nij", u, u)
        across = (rho * self.angular_urad * 1e-6) ** 2
        return self.radial_mm**2 * along + across[:, None, None] * (np.eye(3) - along)

    def whitening(self, points_mm: Array) -> Array:
        """(N, 3, 3) W = C^(-1/2) at ``points_mm`` (symmetric; W C W = I)."""
        rho = np.linalg.norm(points_mm, axis=1)
        u = points_mm / rho[:, None]
        along = np.einsum("ni,nj->nij", u, u)
        across = 1.0 / (rho * self.angular_urad * 1e-6)
        return along / self.radial_mm + across[:, None, None] * (np.eye(3) - along)

    def sample(self, points_mm: Array, rng: np.random.Generator) -> Array:
        """(N, 3) noise at ``points_mm``: a range error along the beam and two angle errors,
        each a displacement of rho x angle across it (the simulator's side: built from the
        beam's own directions, not from :meth:`whitening`)."""
        rho = np.linalg.norm(points_mm, axis=1)
        u = points_mm / rho[:, None]
        helper = np.where(np.abs(u[:, [2]]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = np.cross(u, helper)
        e1 /= np.linalg.norm(e1, axis=1)[:, None]
        e2 = np.cross(u, e1)
        z = rng.standard_normal((len(points_mm), 3))
        across = rho * self.angular_urad * 1e-6
        return (self.radial_mm * z[:, [0]] * u + across[:, None] * (z[:, [1]] * e1 + z[:, [2]] * e2))

    def describe(self) -> str:
        return f"tracker:radial_mm={self.radial_mm:g},angular_urad={self.angular_urad:g}"


def parse_noise_model(spec: str) -> TrackerNoise:
    """``tracker:radial_mm=0.01,angular_urad=5`` (either setting may be left out: defaults
    0.01 mm and 5 urad) -> :class:`TrackerNoise`; anything else is refused by name."""
    kind, _, settings = spec.partition(":")
    if kind.strip() != "tracker":
        raise ParameterError(f"unknown noise model {kind.strip()!r} in {spec!r}; known: "
                             "tracker:radial_mm=R,angular_urad=A")
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in settings.split(","))):
        name, eq, text = item.partition("=")
        name = name.strip()
        if not eq or name not in ("radial_mm", "angular_urad"):
            raise ParameterError(f"noise model {spec!r}: {item!r} is not radial_mm=R or angular_urad=A")
        try:
            values[name] = float(text)
        except ValueError:
            raise ParameterError(f"noise model {spec!r}: {name} must be a number, "
                                 f"got {text.strip()!r}") from None
    return TrackerNoise(**values)


class TrackerWeighted(MeasurementModel):
    """An instrument whose readings a tracker's noise model may weigh (``noise``; None: unit
    weights): a point, several reflectors. Its options, and what a record keeps, are that model."""

    noise: TrackerNoise | None

    @classmethod
    def from_options(cls, em: ErrorModel, data: MeasurementSet,
                     options: MeasurementOptions) -> MeasurementModel:
        return cls.for_data(em, data, noise=options.noise)

    def settings(self) -> tuple[dict[str, float], dict[str, Any]]:
        """``tracker_radial_mm``, ``tracker_angular_urad``; none for unit weights, whose noise the
        fit estimates."""
        if self.noise is None:
            return {}, {}
        return {"tracker_radial_mm": float(self.noise.radial_mm),
                "tracker_angular_urad": float(self.noise.angular_urad)}, {}

    @classmethod
    def from_settings(cls, em: ErrorModel, data: MeasurementSet, noise: dict[str, float],
                      reference: dict[str, Any], cameras: tuple[Any, ...] = (),
                      source: str = "") -> MeasurementModel:
        """Its stated noise as its constructor's keywords, the tracker's as a noise model."""
        options: dict[str, Any] = {k: v for k, v in noise.items() if not k.startswith("tracker_")}
        if "tracker_radial_mm" in noise and "tracker_angular_urad" in noise:
            options["noise"] = TrackerNoise(noise["tracker_radial_mm"], noise["tracker_angular_urad"])
        return cls.for_data(em, data, **options)
