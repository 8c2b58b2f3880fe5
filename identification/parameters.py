"""The parameters of a calibration, typed: what each number is, its unit, where it sits.

A :class:`Parameter` is one scalar: the element it belongs to (``frame3``, a generalized
error frame; later a joint, a reflector, a camera or a plane), its kind (``trans``,
``rot``, ...), its axis and its unit. Its name, ``frame3.trans_x``, is derived, never
parsed back by the code that uses it. A :class:`ParameterLayout` is an ordered tuple of
them: the layout of a parameter vector, which knows each entry's index, unit and kind; a
:class:`ParameterVector` is a layout with values.

The geometric layout of a chain with n joints is 6 (n + 1) parameters, frame by frame,
in the order of :data:`ta40_pin.generalized_errors.ERROR_NAMES`: translations in mm along
the frame's x, y, z, then rotations in rad about them.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ta40_pin.errors import ParameterError
from ta40_pin.generalized_errors import ERROR_NAMES

__all__ = ["Parameter", "ParameterLayout", "ParameterVector", "geometric_layout"]

UNITS = {"trans": "mm", "rot": "rad"}
"""Unit of each geometric kind."""


@dataclass(frozen=True)
class Parameter:
    """One scalar parameter: ``frame.kind_axis`` in ``unit``."""

    frame: str
    """The element it belongs to: ``frame{k}`` for generalized error frame k, ``joint{i}``
    for a joint term of the i-th chain joint (1-based, as the CSV's q{i})."""
    kind: str
    """``trans`` or ``rot`` for a generalized error; ``compliance``, ``sin1``, ``cos1``, ...
    for a joint term (:mod:`identification.terms`)."""
    axis: str = ""
    """``x``, ``y`` or ``z``, or empty for a scalar of its kind."""
    unit: str = "mm"

    @property
    def name(self) -> str:
        return f"{self.frame}.{self.kind}_{self.axis}" if self.axis else f"{self.frame}.{self.kind}"

    @property
    def is_translation(self) -> bool:
        """A length (mm) rather than an angle: compared as a displacement as it is."""
        return self.unit == "mm"

    @property
    def frame_index(self) -> int | None:
        """k for ``frame{k}``, else None."""
        digits = self.frame[5:] if self.frame.startswith("frame") else ""
        return int(digits) if digits.isdigit() else None

    @property
    def joint_index(self) -> int | None:
        """i (0-based, chain order) for a joint term ``joint{i + 1}.*``, else None."""
        digits = self.frame[5:] if self.frame.startswith("joint") else ""
        return int(digits) - 1 if digits.isdigit() else None

    def displacement_mm(self, value: float, lever_mm: float = 1000.0) -> float:
        """|value| as a displacement: mm for a length, mm at ``lever_mm`` for an angle in rad."""
        return abs(value) * (1.0 if self.is_translation else lever_mm)

    def __str__(self) -> str:
        return self.name


def geometric_parameter(frame: int, error: str) -> Parameter:
    """``frame{frame}.{error}`` for one of :data:`ERROR_NAMES`."""
    kind, axis = error.split("_")
    return Parameter(f"frame{frame}", kind, axis, UNITS[kind])


@dataclass(frozen=True)
class ParameterLayout(Sequence[Parameter]):
    """An ordered set of parameters: the layout of a parameter vector."""

    parameters: tuple[Parameter, ...]

    def __post_init__(self) -> None:
        if len(set(self.names)) != len(self.names):
            raise ParameterError("a parameter layout cannot hold the same name twice")

    @cached_property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.names)}

    def index(self, name: str) -> int:  # type: ignore[override]  # by name, not Sequence.index(value)
        """Position of ``name``; the error lists the names that exist."""
        try:
            return self._index[name]
        except KeyError:
            raise ParameterError(f"no parameter {name!r}; the layout has {', '.join(self.names)}") from None

    @overload
    def __getitem__(self, i: int | str) -> Parameter: ...
    @overload
    def __getitem__(self, i: slice) -> tuple[Parameter, ...]: ...
    def __getitem__(self, i: int | str | slice) -> Parameter | tuple[Parameter, ...]:
        """The parameter at index ``i`` or named ``i``; a slice gives a tuple."""
        if isinstance(i, str):
            return self.parameters[self.index(i)]
        return self.parameters[i]

    def __len__(self) -> int:
        return len(self.parameters)

    def __iter__(self) -> Iterator[Parameter]:
        return iter(self.parameters)

    def __contains__(self, item: object) -> bool:
        name = item.name if isinstance(item, Parameter) else item
        return name in self._index

    @cached_property
    def translation_mask(self) -> NDArray[np.bool_]:
        return np.array([p.is_translation for p in self.parameters], bool)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(p.unit for p in self.parameters)

    def subset(self, indices: Sequence[int]) -> ParameterLayout:
        return ParameterLayout(tuple(self.parameters[i] for i in indices))

    def vector(self, values: ArrayLike) -> ParameterVector:
        return ParameterVector(self, np.asarray(values, float))

    def zeros(self) -> ParameterVector:
        return ParameterVector(self, np.zeros(len(self)))


def geometric_layout(n_frames: int) -> ParameterLayout:
    """The 6 generalized errors of frames 0 .. n_frames - 1, frame by frame."""
    return ParameterLayout(tuple(geometric_parameter(k, e) for k in range(n_frames) for e in ERROR_NAMES))


@dataclass(frozen=True, eq=False)
class ParameterVector:
    """Values on a layout: ``vector["frame2.trans_x"]``, ``vector.frame(2)``."""

    layout: ParameterLayout
    values: NDArray[np.float64]

    def __post_init__(self) -> None:
        values = np.asarray(self.values, float)
        if values.shape != (len(self.layout),):
            raise ParameterError(f"{len(self.layout)} values are needed for this layout, got shape "
                                 f"{values.shape}")
        object.__setattr__(self, "values", values)

    def __getitem__(self, name: str) -> float:
        return float(self.values[self.layout.index(name)])

    def frame(self, k: int) -> NDArray[np.float64]:
        """The 6 generalized errors of frame k (mm, rad), in ERROR_NAMES order."""
        start = self.layout.index(f"frame{k}.{ERROR_NAMES[0]}")
        return self.values[start: start + 6]
