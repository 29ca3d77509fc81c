"""The processed episode on disk: what conversion writes and validation reads.

    <data_dir>/processed/<task>/<NNNN>/      same index as the raw episode
        rgb/<camera>/<frame:06d>.png         lossless RGB (PNG stores it as BGR; cv2 reads BGR)
        depth/<camera>/<frame:06d>.png       uint16 millimetres, 0 = invalid
        timestamps/<camera>.npy              int64 ns on the reference clock, one per frame
        lowdim.npz                           grid timestamps, joints (N,14), commands, every
                                             robot key on the grid, per-camera sync error
        cameras.json                         K, distortion, size, serial, model, role, rotation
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


def frame_file(index: int) -> str:
    return f"{index:06d}.png"
