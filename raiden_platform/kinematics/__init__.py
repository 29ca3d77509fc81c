"""Kinematics and calibration of the rig: forward kinematics of the YAM arms from their
MuJoCo models (`model.ArmKinematics`), pose layouts (`poses`), and the calibration result
(`calibration`). Pure: no database, no orchestrator. Importing this package loads no MuJoCo;
`kinematics.model` does."""

from raiden_platform.kinematics.model_files import DEFAULT_MODEL, MODEL_NAMES

__all__ = ["DEFAULT_MODEL", "MODEL_NAMES"]
