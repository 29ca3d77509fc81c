"""Every exception raiden-platform raises on purpose.

    RaidenError
    ├── UserError                 the operator can fix it (CLI: one line, exit 2)
    │   ├── ConfigError           bad settings, TOML or environment
    │   │   └── CalibrationFileError  a calibration file that cannot be used
    │   ├── DataDirError          the data directory cannot be created or written
    │   ├── NotFoundError         an unknown task, teacher, rig or episode
    │   ├── AlreadyExistsError    a duplicate name
    │   ├── InvalidNameError      a name that is not a valid slug
    │   ├── DatabaseUnavailableError   the database URL cannot be reached
    │   ├── PrefectUnavailableError    the Prefect API (or its work pool) cannot be reached
    │   ├── SchemaOutOfDateError  the database is behind the code's migrations
    │   ├── StateTransitionError  an episode is not in a state that allows the request
    │   ├── StaleReviewError      a review form older than the episode's last review change
    │   ├── DeviceNotFoundError   a configured camera or CAN channel is absent
    │   └── CalibrationError      `raiden calibrate` cannot give a usable result
    ├── StorageError              an object store failed: UploadError, ChecksumMismatchError,
    │                             RawEpisodeUnavailableError (not in this data dir nor the store)
    ├── EpisodeDataError          a raw episode file cannot be read at all (missing, corrupt)
    ├── ConcurrentUpdateError     another worker changed the row first (retry)
    ├── Interrupted               Ctrl-C or SIGTERM; says what was kept (CLI: exit 130)
    └── DeviceError               hardware failing at run time
        ├── CanBusError           the CAN interface itself failed (send, receive, open)
        ├── DeviceTimeoutError    a motor, handle or camera did not answer in time
        ├── MotorFaultError       a motor reported a fault code
        └── CameraError           a camera SDK call failed

Later layers add their own branches here (episode data, storage), so the CLI keeps one
error boundary.
"""

from __future__ import annotations


class RaidenError(Exception):
    """Base of every deliberate raiden-platform error."""


class UserError(RaidenError):
    """Something the operator can fix; the CLI prints it as one line."""


class ConfigError(UserError):
    """Invalid settings, environment variable or config file."""


class DataDirError(UserError):
    """The data directory is missing and cannot be created, or is not writable."""


class NotFoundError(UserError):
    """A named thing (task, teacher, rig, episode) does not exist."""

    def __init__(self, kind: str, key: str, hint: str = "") -> None:
        self.kind = kind
        self.key = key
        message = f"unknown {kind} {key!r}"
        super().__init__(f"{message}: {hint}" if hint else message)


#: What to do about a task name that names none (`catalog.get_task`, `raiden status --task`).
UNKNOWN_TASK_HINT = "see `raiden task list`, or add it with `raiden task add`"


class AlreadyExistsError(UserError):
    """A unique name is taken."""

    def __init__(self, kind: str, key: str) -> None:
        self.kind = kind
        self.key = key
        super().__init__(f"{kind} {key!r} already exists")


class InvalidNameError(UserError):
    """A name that must be a slug is not one."""


class EpisodeIndexTakenError(UserError):
    """Registering an episode whose task/index another live episode (or another directory)
    already holds. One line naming the episode."""

    def __init__(self, episode: str, holder: str) -> None:
        self.episode = episode
        self.holder = holder
        super().__init__(f"episode {episode} is already taken by {holder}: not registered")


class UpstreamChangedError(UserError):
    """An imported upstream episode whose files changed on disk since its import."""

    def __init__(self, episode: str, path: str, problem: str) -> None:
        self.episode = episode
        self.path = path
        super().__init__(f"{path}: {problem} since episode {episode} was imported; refused "
                         "(restore the file, or import it under another task)")  # fmt: skip


class DatabaseUnavailableError(UserError):
    """The database cannot be reached. The message never carries a password."""


class PrefectUnavailableError(UserError):
    """The Prefect API does not answer at its URL, or lacks what a command needs (a work
    pool). One line: what was tried, where, and what to do."""


class SchemaOutOfDateError(UserError):
    """The database schema is older (or newer) than the code's migrations."""


class StateTransitionError(UserError):
    """A requested episode state change is not allowed from the current state."""

    def __init__(self, machine: str, current: str, requested: str, episode: str = "") -> None:
        self.machine = machine
        self.current = current
        self.requested = requested
        self.episode = episode
        where = f"episode {episode}: " if episode else ""
        super().__init__(f"{where}{machine} state cannot go from {current!r} to {requested!r}")


class StaleReviewError(UserError):
    """A review change was made against an older review of the episode (a stale form): the
    episode was reviewed again since, and nothing was changed."""


class ConcurrentUpdateError(RaidenError):
    """The row changed between read and write; the caller may retry."""


class Interrupted(RaidenError):
    """The operator pressed Ctrl-C (or a supervisor sent SIGTERM). The message says what
    was kept; the CLI prints it as one line and exits 130."""


class DeviceNotFoundError(UserError):
    """A device named in the rig config is not there (camera serial, CAN channel)."""


class CalibrationError(UserError):
    """A calibration that must not be stored: a camera that never saw the board (the
    message names the poses that did and did not), or a reprojection error over threshold."""


class DeviceError(RaidenError):
    """Hardware failing at run time. `device` names the bus, motor or camera."""

    def __init__(self, message: str, device: str = "") -> None:
        self.device = device
        super().__init__(message)


class CanBusError(DeviceError):
    """The CAN interface failed (open, send or receive)."""


class DeviceTimeoutError(DeviceError):
    """A device did not answer within its deadline."""


class MotorFaultError(DeviceError):
    """A motor reported a fault in its status nibble."""

    def __init__(self, bus: str, motor_id: int, code: int, fault: str) -> None:
        self.bus = bus
        self.motor_id = motor_id
        self.code = code
        self.fault = fault
        super().__init__(
            f"motor {motor_id} on bus {bus!r} reports fault 0x{code:X} ({fault})",
            device=f"{bus}/motor{motor_id}",
        )


class CameraError(DeviceError):
    """A camera SDK call failed."""


class EmergencyStop(RaidenError):
    """The operator asked for a soft e-stop: the followers hold, then go home, and the
    session ends. Not a fault of the rig."""


# --- storage (raiden_platform.storage) ---


class StorageError(RaidenError):
    """An object store operation failed (S3 or the local store); usually worth a retry.

    `key` and `bucket` (empty for the local store) name the object. Messages never carry
    credentials."""

    def __init__(self, message: str, *, key: str = "", bucket: str = "") -> None:
        self.key = key
        self.bucket = bucket
        super().__init__(message)


class UploadError(StorageError):
    """Sending an object failed; the key keeps its old object (or none), never a partial one."""


class ChecksumMismatchError(StorageError):
    """Bytes do not have the SHA-256 they were declared with: the local file (changed since it
    was hashed) or the stored object (damaged on the way). `found_in` says which."""

    def __init__(
        self,
        message: str,
        *,
        key: str,
        expected: str,
        actual: str,
        found_in: str,
        bucket: str = "",
    ) -> None:
        self.expected = expected
        self.actual = actual
        self.found_in = found_in
        super().__init__(message, key=key, bucket=bucket)


class RawEpisodeUnavailableError(StorageError):
    """A worker has the raw episode neither in its data dir nor in the object store (the rig has
    not uploaded it yet, or its upload failed): the episode is given back, not failed."""


# --- episode data (raiden_platform.conversion) ---


class EpisodeDataError(RaidenError):
    """A raw episode file that cannot be read at all (missing, corrupt container).

    `path` names the file; the message names it too."""

    def __init__(self, message: str, *, path: str) -> None:
        self.path = path
        super().__init__(message)


# --- datasets (raiden_platform.datasets) ---


class DatasetError(UserError):
    """A dataset cannot be built or read as asked: a processed episode that fails its
    manifest, a codec this PyAV lacks, a directory that is not a LeRobot dataset, a full disk.
    The message names the file or value and what to do."""


# --- kinematics and calibration (raiden_platform.kinematics) ---


class CalibrationFileError(ConfigError):
    """A calibration file that cannot be used: unreadable, a missing camera, a rotation that
    is not orthonormal, a NaN, an unknown format version. One line naming file and field;
    nothing is changed."""

    def __init__(self, path: str, field: str, problem: str) -> None:
        self.path = path
        self.field = field
        super().__init__(f"calibration file {path}: {field}: {problem}")
