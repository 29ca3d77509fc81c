"""The processed episode on disk: what conversion writes and validation reads.

    <data_dir>/processed/<task>/<NNNN>/      same index as the raw episode
        rgb/<camera>/<frame:06d>.png         lossless RGB (PNG stores it as BGR; cv2 reads BGR)
        depth/<camera>/<frame:06d>.png       uint16 millimetres, 0 = invalid
        timestamps/<camera>.npy              int64 ns on the reference clock, one per frame
        lowdim.npz                           grid timestamps, joints (N,14), commands, every
                                             robot key on the grid, per-camera sync error,
                                             grasp-site poses (N,4,4) per side, measured and
                                             commanded, upstream's 26-D `actual_poses` and
                                             `action`, `T_left_from_right` (4,4) if calibrated
        extrinsics/<camera>.npy              wrist cameras, calibrated: (N,4,4) camera -> left
                                             arm base at each frame
        cameras.json                         K, distortion, size, serial, model, role, rotation,
                                             extrinsics (or `calibrated: false` and why)
        metadata.json                        episode, source manifest sha256, converter
                                             version, parameters, frame count, sync stats
        manifest.json                        sha256 and size of every file; written last

Frame i of every camera and row i of lowdim.npz belong to the same grid time. The directory
appears whole (it is built in a staging directory and renamed) or not at all.
"""

from __future__ import annotations

RGB_DIR = "rgb"
DEPTH_DIR = "depth"
TIMESTAMPS_DIR = "timestamps"
LOWDIM_FILE = "lowdim.npz"
CAMERAS_FILE = "cameras.json"
METADATA_FILE = "metadata.json"
MANIFEST_FILE = "manifest.json"
STAGING_PREFIX = ".staging-"
REPLACED_PREFIX = ".replaced-"

# lowdim.npz keys
GRID_KEY = "timestamps"  # int64 ns on the reference clock
JOINTS_KEY = "joints"  # (N, 7 per follower): [left arm 6, left gripper, right arm 6, right gripper]
JOINTS_CMD_KEY = "joints_cmd"  # the same layout, commanded (hold-last)
SYNC_ERROR_PREFIX = "sync_error_ns_"  # + camera: frame time - grid time, int64 ns
FRAME_INDEX_PREFIX = "source_frame_"  # + camera: the camera's frame number used for the slot
POSE_PREFIX = "ee_pose_"  # + side: (N, 4, 4) grasp site of the measured joints, own base
POSE_CMD_PREFIX = "ee_pose_cmd_"  # + side: the same of the commanded joints
ACTUAL_POSES_KEY = "actual_poses"  # (N, 13 per follower) [pos3, rot9 row-major, grip], measured
ACTION_KEY = "action"  # the same layout, commanded (upstream's `action`)
T_LEFT_FROM_RIGHT_KEY = "T_left_from_right"  # (4, 4) right arm base -> left arm base
#: lowdim arrays that hold one value for the episode, not one row per frame.
EPISODE_KEYS = (T_LEFT_FROM_RIGHT_KEY,)
EXTRINSICS_DIR = "extrinsics"


def frame_file(index: int) -> str:
    return f"{index:06d}.png"
