"""The simulated rig: DM motors answering on a CAN bus (in this process or its own), a
human-like demonstration moving the leaders, and cameras recording through the real
pyrealsense2 SDK. The drivers cannot tell it from hardware."""
