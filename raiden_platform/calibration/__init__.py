"""Camera calibration from views of a ChArUco board: board detection, the wrist cameras'
hand-eye transforms, the scene cameras' poses and the transform between the two arms' bases.

Pure: it takes images, intrinsics and gripper poses and returns values; it never opens a
device, a database or a file (the capture on the rig is recording/calibration_capture.py, the
command is cli/calibrate_command.py).
"""
