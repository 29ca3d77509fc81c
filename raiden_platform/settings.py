"""Settings: one object, read from `RAIDEN_*` environment variables and an optional TOML file.

Build it at the edge (CLI, flow context) with `load_settings()` and pass plain values down;
there is no module-level instance. Priority, highest first: environment, TOML file, defaults.
"""

# No `from __future__ import annotations`: pydantic would evaluate every annotation string
# when it builds the model, and `raiden status` builds this one.
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import Field, SecretStr, ValidationError
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from raiden_platform.conversion.thresholds import ValidationThresholds

if TYPE_CHECKING:  # the converter (and OpenCV) loads only when converting
    from raiden_platform.conversion.pipeline import ConversionOptions
from raiden_platform.errors import ConfigError

CONFIG_FILE_ENV = "RAIDEN_CONFIG_FILE"
DEFAULT_CONFIG_FILE = Path("raiden.toml")


class Settings(BaseSettings):
    """Everything a raiden process needs to know about its environment."""

    model_config = SettingsConfigDict(env_prefix="RAIDEN_", extra="forbid", frozen=True)

    data_dir: Path = Field(default=Path("data"), description="root of raw/, processed/, ...")
    database_url: SecretStr | None = Field(
        default=None, description="SQLAlchemy URL; default sqlite:///<data_dir>/raiden.db"
    )
    s3_bucket: str | None = Field(default=None, description="upload target; unset = local store")
    s3_prefix: str = Field(default="raiden", description="key prefix inside the bucket")
    s3_endpoint_url: str | None = Field(default=None, description="S3 API endpoint (MinIO, moto)")
    rig: str = Field(default="sim", description="name of this rig")
    claim_ttl_s: float = Field(default=3600.0, gt=0, description="stale work claims expire")
    log_level: str = Field(default="INFO", description="logging level for raiden loggers")
    # Conversion (`raiden convert` and the flows): PNG level, ZED depth, and the checks.
    png_compression: int = Field(default=1, ge=0, le=9, description="PNG zlib level (lossless)")
    keep_source_png: bool = Field(
        default=True, description="write PNGs a recording stores as they are where unchanged"
    )
    encode_threads: int = Field(default=0, ge=0, description="PNG encoder threads; 0 = cores")
    zed_depth_mode: str = Field(default="NEURAL", description="ZED SDK depth mode for conversion")
    validation: ValidationThresholds = Field(
        default_factory=ValidationThresholds, description="the [validation] thresholds"
    )
    # Processing (flows/): schedules, concurrency and retries.
    sweep_interval_s: float = Field(default=120.0, gt=0, description="how often `sweep` runs")
    sweep_limit: int = Field(default=50, ge=1, description="episodes one sweep claims at most")
    episode_concurrency: int = Field(default=2, ge=1, description="episodes processed at once")
    zed_gpu_slots: int = Field(default=1, ge=1, description="ZED conversions at once per worker")
    s3_max_attempts: int = Field(default=5, ge=1, description="boto3 attempts per S3 request")
    upload_retries: int = Field(default=4, ge=0, description="retries of a failed upload")
    upload_retry_delay_s: float = Field(default=5.0, ge=0, description="first retry delay")
    db_retries: int = Field(default=5, ge=0, description="retries of a transient DB error")
    db_retry_delay_s: float = Field(default=1.0, ge=0, description="first DB retry delay")
    # Review (`raiden web`, `raiden label`): who reviews, and where the console is.
    user: str | None = Field(default=None, description="reviewer name; unset = the OS user")
    web_url: str | None = Field(default=None, description="the console's URL, for links to it")
    web_token: SecretStr | None = Field(
        default=None, description="token the console asks for; needed to bind off loopback"
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Init values carry the TOML file, so the environment overrides them.
        return (env_settings, init_settings)

    def conversion_options(self) -> "ConversionOptions":
        """The converter's options these settings ask for (`raiden convert` and the flows)."""
        from raiden_platform.conversion.pipeline import ConversionOptions

        return ConversionOptions(
            png_compression=self.png_compression,
            keep_source_png=self.keep_source_png,
            encode_threads=self.encode_threads,
            zed_depth_mode=self.zed_depth_mode,
            max_robot_gap_ms=self.validation.max_robot_gap_ms,
        )

    @property
    def resolved_database_url(self) -> str:
        """The database URL to connect to (contains the password: never log it)."""
        if self.database_url is not None:
            return self.database_url.get_secret_value()
        return f"sqlite:///{(self.data_dir / 'raiden.db').as_posix()}"

    @property
    def reviewer(self) -> str:
        """Who a review change is recorded as: RAIDEN_USER, else the OS user."""
        if self.user and self.user.strip():
            return self.user.strip()
        import getpass

        try:
            return getpass.getuser()
        except (OSError, KeyError):  # no login name and no passwd entry (some containers)
            return f"uid-{os.getuid()}"

    @property
    def display_database_url(self) -> str:
        """The database URL with any password replaced by ***."""
        return redact_url(self.resolved_database_url)


_PASSWORD_IN_URL = re.compile(r"(?P<head>[a-z][a-z0-9+.-]*://[^:/@\s]*:)[^@\s]*@", re.I)


def redact_url(url: str) -> str:
    """Replace the password in a URL with ***; safe on unparsable input."""
    return _PASSWORD_IN_URL.sub(r"\g<head>***@", url)


def _find_config_file(explicit: Path | None) -> Path | None:
    if explicit is not None:
        if not explicit.is_file():
            raise ConfigError(f"config file {explicit} does not exist")
        return explicit
    from_env = os.environ.get(CONFIG_FILE_ENV)
    if from_env:
        path = Path(from_env)
        if not path.is_file():
            raise ConfigError(f"{CONFIG_FILE_ENV}={from_env}: no such file")
        return path
    return DEFAULT_CONFIG_FILE if DEFAULT_CONFIG_FILE.is_file() else None


def _read_config_file(path: Path) -> dict[str, Any]:
    import tomllib  # only when there is a file

    try:
        values = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from exc
    unknown = sorted(set(values) - set(Settings.model_fields))
    if unknown:
        known = ", ".join(Settings.model_fields)
        raise ConfigError(f"{path}: unknown setting {unknown[0]!r} (known: {known})")
    # A relative data_dir in a file means relative to that file, not to the cwd.
    if isinstance(values.get("data_dir"), str) and not Path(values["data_dir"]).is_absolute():
        values["data_dir"] = str(path.parent / values["data_dir"])
    return values


def load_settings(config_file: Path | None = None, **overrides: Any) -> Settings:
    """Read settings from the environment and the TOML file (explicit, `RAIDEN_CONFIG_FILE`,
    or `./raiden.toml`). `overrides` sit at file level: the environment still wins."""
    path = _find_config_file(config_file)
    values = _read_config_file(path) if path else {}
    values.update(overrides)
    try:
        settings = Settings(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or "settings"
        source = f"{path}: " if path else ""
        env_name = f"RAIDEN_{field.upper()}"
        raise ConfigError(f"{source}invalid {field} ({env_name}): {first['msg']}") from None
    return settings.model_copy(update={"data_dir": settings.data_dir.expanduser().absolute()})
