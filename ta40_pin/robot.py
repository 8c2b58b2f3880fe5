"""A serial arm as a Pinocchio model with a named tool frame.

:class:`Robot` is an immutable value: building a perturbed arm gives a new Robot, the
nominal one is never touched. Pinocchio works in metres; so does everything here.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from .dh import TA40_DH, DHTable
from .errors import ParameterError, UnknownFrameError, URDFError
from .urdf_gen import TA40_URDF_PATH, dh_to_urdf
from .urdf_io import origin_xml

__all__ = ["Robot", "load_ta40", "ta40_from_dh"]


@dataclass(frozen=True, eq=False)
class Robot:
    """A Pinocchio model, the frame whose position is measured, and where it came from."""

    model: pin.Model
    tool_frame: str
    source: str = "<model>"
    urdf: str | None = None
    """The URDF text the model was built from (None for a model built in code)."""

    def __post_init__(self) -> None:
        if not self.model.existFrame(self.tool_frame):
            raise UnknownFrameError(self.tool_frame, self.frame_names)

    @classmethod
    def from_urdf(cls, urdf: str | Path, tool_frame: str = "tool") -> Robot:
        """Load a URDF, given as a path or as the XML text itself."""
        text, source = _read_urdf(urdf)
        try:
            model = pin.buildModelFromXML(text)
        except (RuntimeError, ValueError) as err:
            raise URDFError(source, f"Pinocchio cannot parse it: {err}") from err
        if model.nq != model.nv:
            raise URDFError(
                source,
                "only revolute and prismatic joints are supported "
                f"(nq={model.nq}, nv={model.nv})",
            )
        robot = cls(model, tool_frame, source, text)
        robot._refuse_mimic_joints()
        return robot

    @property
    def chain_joint_names(self) -> list[str]:
        """The joints from the root to the tool frame, root first."""
        joint = self.model.frames[self.tool_frame_id].parentJoint
        names = []
        while joint > 0:
            names.append(self.model.names[joint])
            joint = self.model.parents[joint]
        return names[::-1]

    def _refuse_mimic_joints(self) -> None:
        """A ``<mimic>`` joint in the measured chain moves with another joint; Pinocchio
        (and so every model here) would take it as independent: refuse it, named.
        Mimic joints outside the chain (a gripper's fingers) change nothing and pass."""
        if self.urdf is None or "<mimic" not in self.urdf:
            return
        try:
            tree = ET.fromstring(self.urdf)
        except ET.ParseError as err:
            raise URDFError(self.source, f"malformed XML: {err}") from err
        chain = set(self.chain_joint_names)
        for joint in tree.iter("joint"):
            mimic = joint.find("mimic")
            if mimic is not None and joint.get("name") in chain:
                raise URDFError(
                    self.source,
                    f"joint {joint.get('name')!r} is a mimic joint (it follows joint "
                    f"{mimic.get('joint')!r}) on the chain to {self.tool_frame!r}: mimic joints "
                    "are not supported; declare it an independent joint and measure its angle",
                )

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.model.frames]

    @property
    def joint_names(self) -> list[str]:
        return list(self.model.names)[1:]

    @property
    def lower_rad(self) -> NDArray[np.float64]:
        return np.array(self.model.lowerPositionLimit)

    @property
    def upper_rad(self) -> NDArray[np.float64]:
        return np.array(self.model.upperPositionLimit)

    def frame_id(self, name: str) -> int:
        """Pinocchio frame index of ``name``; lists the existing frames if unknown."""
        if not self.model.existFrame(name):
            raise UnknownFrameError(name, self.frame_names)
        return self.model.getFrameId(name)

    @property
    def tool_frame_id(self) -> int:
        return self.frame_id(self.tool_frame)

    def with_tool(self, parent_link: str, offset: pin.SE3, name: str = "tool") -> Robot:
        """A new Robot whose tool is a new link ``name``, ``offset`` (m) from ``parent_link``.

        The link is added to the URDF text with a fixed joint ``{name}_joint``.
        """
        if self.urdf is None:
            raise ParameterError("with_tool needs a Robot built from a URDF")
        links = [f.name for f in self.model.frames if f.type == pin.FrameType.BODY]
        if parent_link not in links:
            raise UnknownFrameError(parent_link, links)
        if self.model.existFrame(name):
            raise URDFError(self.source, f"already has a frame {name!r}: choose another tool name")
        link = (
            f'<link name="{name}"/><joint name="{name}_joint" type="fixed">'
            f'<parent link="{parent_link}"/><child link="{name}"/>{origin_xml(offset)}</joint>'
        )
        end = self.urdf.rindex("</robot>")
        text = self.urdf[:end] + link + "\n" + self.urdf[end:]
        model = pin.buildModelFromXML(text)
        robot = Robot(model, name, f"{self.source} + tool link {name!r}", text)
        robot._refuse_mimic_joints()
        return robot

    def random_configurations(self, n: int, seed: int = 0) -> NDArray[np.float64]:
        """``n`` configurations uniform over the joint limits, shape (n, nq), rad."""
        rng = np.random.default_rng(seed)
        return rng.uniform(self.lower_rad, self.upper_rad, size=(n, self.nq))


def _read_urdf(urdf: str | Path) -> tuple[str, str]:
    if isinstance(urdf, str) and urdf.lstrip().startswith("<"):
        return urdf, "<urdf text>"
    path = Path(urdf)
    try:
        return path.read_text(), str(path)
    except (OSError, UnicodeDecodeError) as err:
        raise URDFError(str(path), f"cannot read it ({err.__class__.__name__}: {err})") from err


def load_ta40() -> Robot:
    """The bundled nominal TA-40 (``urdf/ta40.urdf``), tool frame ``tool``."""
    return Robot.from_urdf(TA40_URDF_PATH, "tool")


def ta40_from_dh(
    table: DHTable = TA40_DH, errors_mm_rad: ArrayLike | None = None, tool_offset: pin.SE3 | None = None
) -> Robot:
    """A new TA-40-like Robot from a DH table, generalized errors and a tool offset.

    DH offsets are applied to the table first (:meth:`DHTable.with_offsets`);
    ``errors_mm_rad`` (shape (n + 1, 6)) puts the 6 generalized errors on frames
    0..n as exact rigid transforms. Zero offsets and errors give the nominal model.
    """
    return Robot.from_urdf(dh_to_urdf(table, errors_mm_rad, tool_offset), "tool")
