"""What the ZED camera driver and the ZED reader both need from the SDK's `pyzed.sl`."""

from __future__ import annotations

from typing import Any

from raiden_platform.errors import ConfigError


def sdk_member(sl: Any, enum_name: str, member: str, context: str = "ZED") -> Any:
    """`sl.<enum_name>.<member>` (a setting by name, such as a depth mode), or a ConfigError
    that starts with `context` and lists what this SDK offers."""
    enum = getattr(sl, enum_name)
    value = getattr(enum, member, None)
    if value is None:
        offered = ", ".join(m.name for m in enum if m.name != "LAST")
        raise ConfigError(f"{context} {enum_name} {member!r} is not one of {offered}")
    return value
