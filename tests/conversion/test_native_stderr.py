from __future__ import annotations

import logging
import os

import pytest

from raiden_platform.conversion.readers.native_stderr import quiet_native_stderr

BRIDGE = (b"Error:   Received an invalid TCPROS header.  Each element must be prepended.\n"
          b"         at line 85 in /build/rosbag/cpp_common/src/header.cpp\n")  # fmt: skip


def test_console_bridge_messages_become_debug_records_and_the_rest_passes(
    capfd: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG, "raiden_platform.conversion.readers.native_stderr")
    with quiet_native_stderr(), quiet_native_stderr():  # nested: one pipe, refcounted
        os.write(2, BRIDGE)
        os.write(2, b"Error: a line of someone else\nplain text\n")
    assert capfd.readouterr().err == "Error: a line of someone else\nplain text\n"
    assert "librealsense: Error:   Received an invalid TCPROS header" in caplog.text
    os.write(2, BRIDGE[:20] + b"\n")  # after the last reader left, fd 2 is the real one again
    assert capfd.readouterr().err == BRIDGE[:20].decode() + "\n"
