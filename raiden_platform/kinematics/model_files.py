"""Where the YAM's MuJoCo models are: the MJCF files shipped in the `yam-common` distribution.

They are found through the distribution's file list (importlib.metadata), never by importing
`yam_common`: its import configures logging as a side effect. The wheel ships the MJCF
without the collision meshes it names, so `model_xml` drops the mesh assets and mesh geoms;
kinematics needs only the bodies, joints and sites.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path

from raiden_platform.errors import ConfigError

DISTRIBUTION = "yam-common"
MODEL_DIR = "yam_common/robot_models/yam"
#: The models an arm may name in the rig config (`model = "..."`).
MODEL_NAMES = ("yam", "yam_4310_linear", "yam_teaching_handle")
#: Upstream's follower: the YAM with the linear DM4310 gripper.
DEFAULT_MODEL = "yam_4310_linear"
#: Upstream's leader: the YAM with the teaching handle (it has `tcp_site`, no `grasp_site`).
LEADER_MODEL = "yam_teaching_handle"


def check_model_name(name: str) -> str:
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown arm model {name!r}; known: {', '.join(MODEL_NAMES)}")
    return name


@functools.cache
def model_path(name: str) -> Path:
    """The MJCF file of model `name` inside the installed distribution."""
    check_model_name(name)
    try:
        dist = metadata.distribution(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        raise ConfigError(
            f"arm model {name!r} needs the package {DISTRIBUTION} (pip install {DISTRIBUTION})"
        ) from None
    wanted = f"{MODEL_DIR}/{name}.xml"
    for file in dist.files or ():
        if file.as_posix() == wanted:
            path = Path(str(dist.locate_file(file)))
            if path.is_file():
                return path
    raise ConfigError(f"{DISTRIBUTION} {dist.version} has no {wanted}")


@functools.cache
def model_xml(name: str) -> str:
    """The MJCF text of model `name`, without the mesh assets the wheel does not ship."""
    root = ET.fromstring(model_path(name).read_text(encoding="utf-8"))
    for asset in root.findall("asset"):
        root.remove(asset)
    for parent in root.iter():
        for geom in [g for g in parent.findall("geom") if g.get("type") == "mesh"]:
            parent.remove(geom)
    compiler = root.find("compiler")
    if compiler is not None:
        compiler.attrib.pop("meshdir", None)
    return ET.tostring(root, encoding="unicode")
