"""A character the user brings as their own MuJoCo model (a humanoid robot), as a value.

`RobotModel` holds the model's MJCF text and the files it reads (meshes), so that a stage can
compile it (`mujoco.MjSpec.from_string(xml, assets=assets)`) without touching the filesystem.
`mocap.io.robot_mjcf.load_robot` reads and checks one from a file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from mocap._frozen import frozen_mapping

__all__ = ["RobotModel"]


@dataclass(frozen=True)
class RobotModel:
    """The user's own MJCF model of a character.

    Attributes:
        name: the model's name (the file's stem), as the character's skeleton is named.
        xml: the model's MJCF text (the file's own).
        assets: file name -> bytes of every file the model reads (meshes, height fields).
        source: where it was read from (for messages).
    """

    name: str
    xml: str
    assets: Mapping[str, bytes] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "assets", frozen_mapping(dict(self.assets)))
