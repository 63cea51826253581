"""Every setting of the station in one place: defaults < TOML file (`--config FILE`) < `DPSO_`
environment variables < command-line flags.

Nested settings use `__` in the environment: `DPSO_TELEOP__STALE_AFTER=0.3`,
`DPSO_PAD__DEADMAN=5`, `DPSO_RECORDING__MAX_BYTES=...`; lists are JSON:
`DPSO_ALLOWED_ORIGINS='["https://control-room.example"]'`. In TOML the same names, nested as
tables (`[teleop]`, `[pad]`, `[recording]`). Unknown keys are errors: a mistyped safety setting
must not silently fall back to its default.

The teleop limits and the pad mapping are the fields of `TeleopConfig` and `PadMapping`
themselves (their defaults, one source of truth); the rules below only refuse values the
safety rules cannot work with (a deadman on the e-stop button, a non-positive watchdog).
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from app.errors import DpsoError
from app.teleop.mapping import MAX_AXES, MAX_BUTTONS, PadMapping
from app.teleop.records import TeleopConfig

ENV_PREFIX = "DPSO_"
RECORDINGS_DIR = "recordings"  # inside the state directory

# What the teleop limits mean (the fields are TeleopConfig's; these are their descriptions).
TELEOP_DOCS = {
    "stale_after": "s without a fresh sample before the arm holds (`stale`)",
    "takeover_after": "s of staleness after which another operator may take control",
    "default_dt": "s, the length of the first step after (re)gaining control",
    "max_dt": "s of motion one step may carry at most",
    "solve_budget": "s of IK per step at most",
    "min_solve_budget": "s of IK per step at least, however fast samples come",
    "max_branch_jump": "s of motion at joint speed limits past which a rate-mode IK answer is "
                       "refused as a jump to another branch",
    "tolerance_position": "m: a target closer than this is `reached`",
    "tolerance_orientation": "rad: likewise for the orientation",
    "singularity_slow": "smallest singular value below which rate mode slows down",
    "singularity_stop": "smallest singular value at which it is slowed the most",
    "singularity_floor": "the fraction of the commanded speed kept there, in (0, 1]",
    "slow_distance": "m: with a cell, a pair of the arm and an obstacle (or two links) closer "
                     "than this approaches more slowly",
    "stop_distance": "m: and stops approaching here (moving away or along is never slowed)",
}
PAD_DOCS = {
    "deadman": "button held for any motion", "estop": "button that latches the e-stop",
    "home": "button: drive home", "reset": "button: reset the e-stop",
    "mode": "button: rate / absolute mode", "slower": "button: slower speed level",
    "faster": "button: faster speed level", "pitch_up": "button (rate mode)",
    "pitch_down": "button (rate mode)", "roll_left": "button (rate mode)",
    "roll_right": "button (rate mode)", "axis_x": "axis: x", "axis_y": "axis: y",
    "axis_yaw": "axis: yaw", "axis_z": "axis: z (absolute mode: pitch)",
    "deadzone": "stick deflection ignored, in [0, 1)",
    "linear_speed": "m/s at full deflection, normal speed",
    "angular_speed": "rad/s at full deflection, normal speed",
}
BUTTONS = ("deadman", "estop", "home", "reset", "mode", "slower", "faster", "pitch_up",
           "pitch_down", "roll_left", "roll_right")
AXES = ("axis_x", "axis_y", "axis_yaw", "axis_z")


class SettingsError(DpsoError):
    """Settings that cannot be used; the message names the setting."""


def _model_of(cls: type, name: str, docs: dict[str, str], skip: tuple[str, ...] = ()) -> type[BaseModel]:
    """A pydantic model with a frozen dataclass's fields and defaults, refusing unknown keys
    (a field added to the dataclass is a setting at once; tests/test_config.py wants its doc)."""
    hints = typing.get_type_hints(cls)
    fields: dict[str, Any] = {
        f.name: (hints[f.name], Field(f.default, description=docs.get(f.name, "")))
        for f in dataclasses.fields(cls) if f.name not in skip}
    return create_model(name, __config__=ConfigDict(extra="forbid", frozen=True), **fields)


TeleopLimits = _model_of(TeleopConfig, "TeleopLimits", TELEOP_DOCS, skip=("mapping",))
PadSettings = _model_of(PadMapping, "PadSettings", PAD_DOCS)


class RecordingSettings(BaseModel):
    """MCAP recording of operator sessions in `<state_dir>/recordings` (see `app.recording`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: bool = Field(True, description="record every operator session")
    max_bytes: int = Field(2 << 30, ge=1 << 20, description="bytes all recordings may take; "
                                                            "the oldest are deleted first")
    max_age_days: float = Field(90.0, gt=0, description="days a recording is kept at most")
    queue: int = Field(10_000, ge=100, description="records waiting for the writer thread at "
                                                   "most; past it they are dropped and counted")


Port = Annotated[int, Field(ge=0, le=65535)]


class Settings(BaseSettings):
    """The station's settings (docs/settings.md, generated: one row per field)."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, env_nested_delimiter="__",
                                      extra="forbid", frozen=True)

    host: str = Field("127.0.0.1", description="address to listen on")
    port: Port = Field(8000, description="port to listen on (0: any free port)")
    robot: Path | None = Field(None, description="robot JSON file (default: the paper's arm)")
    operator_token: SecretStr | None = Field(
        None, description="operator token (default: generated and printed at start)")
    observer_token: SecretStr | None = Field(
        None, description="token observers must show (default: none needed)")
    workers: int = Field(2, ge=1, le=64, description="solver threads")
    state_dir: Path | None = Field(Path("dpso-state"), description="safety state and recordings")
    allowed_origins: list[str] = Field(
        default_factory=list, description="browser origins allowed besides the station's own")
    max_clients: int = Field(256, ge=1, description="teleop websocket connections at most")
    api_only: bool = Field(False, description="REST IK only: no teleop, no viser, stateless")
    access_log: bool = Field(True, description="uvicorn's line on stdout for every HTTP request "
                                               "(off: ~0.06 ms less a /solve round trip, for "
                                               "replicas behind a proxy that logs them)")
    cell: str | None = Field(None, description="the arm's cell: a shipped cell's name (`vessel`) "
                                               "or a cell file (JSON, or TOML by its .toml "
                                               "suffix); default none: no clearance checked")
    teleop: TeleopLimits = Field(default_factory=TeleopLimits,  # type: ignore[valid-type]
                                 description="the teleop session's limits (TeleopConfig)")
    pad: PadSettings = Field(default_factory=PadSettings,  # type: ignore[valid-type]
                             description="the pad mapping (PadMapping)")
    recording: RecordingSettings = Field(default_factory=RecordingSettings,
                                         description="recording of operator sessions")

    @classmethod
    def settings_customise_sources(cls, settings_cls: type[BaseSettings],
                                   init_settings: PydanticBaseSettingsSource,
                                   env_settings: PydanticBaseSettingsSource,
                                   dotenv_settings: PydanticBaseSettingsSource,
                                   file_secret_settings: PydanticBaseSettingsSource
                                   ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Flags (init) over the environment over the TOML file (`load`'s `config`)."""
        return init_settings, env_settings, TomlConfigSettingsSource(settings_cls)

    @field_validator("cell")
    @classmethod
    def _readable_cell(cls, value: str | None) -> str | None:
        """A bad cell file refuses the settings, naming its line and field."""
        if value is not None:
            from app.cell import load_cell  # loads the compiled kernels: only when asked

            load_cell(value)
        return value

    @model_validator(mode="after")
    def _usable(self) -> Settings:
        t, p = self.teleop, self.pad
        for key in ("stale_after", "takeover_after", "default_dt", "max_dt", "solve_budget",
                    "min_solve_budget", "max_branch_jump", "tolerance_position",
                    "tolerance_orientation", "singularity_stop", "singularity_floor",
                    "stop_distance"):
            if not getattr(t, key) > 0:
                raise ValueError(f"teleop.{key} must be positive")
        if t.takeover_after <= t.stale_after:
            raise ValueError("teleop.takeover_after must be longer than teleop.stale_after")
        if t.min_solve_budget > t.solve_budget:
            raise ValueError("teleop.min_solve_budget must not exceed teleop.solve_budget")
        if t.singularity_slow <= t.singularity_stop:
            raise ValueError("teleop.singularity_slow must be above teleop.singularity_stop")
        if t.slow_distance <= t.stop_distance:
            raise ValueError("teleop.slow_distance must be above teleop.stop_distance")
        if t.singularity_floor > 1:
            raise ValueError("teleop.singularity_floor must be at most 1")
        for names, limit in ((BUTTONS, MAX_BUTTONS), (AXES, MAX_AXES)):
            used: dict[int, str] = {}
            for key in names:
                index = getattr(p, key)
                if not 0 <= index < limit:
                    raise ValueError(f"pad.{key} = {index} is not an index in [0, {limit})")
                if index in used:
                    raise ValueError(f"pad.{key} and pad.{used[index]} are both {index}")
                used[index] = key
        if not 0 <= p.deadzone < 1:
            raise ValueError("pad.deadzone must be in [0, 1)")
        if not (p.linear_speed > 0 and p.angular_speed > 0):
            raise ValueError("pad.linear_speed and pad.angular_speed must be positive")
        return self

    @classmethod
    def load(cls, config: str | Path | None = None, **flags: object) -> Settings:
        """The effective settings: `flags` (None = not given) over DPSO_ variables over the TOML
        file `config`; raises SettingsError naming the bad setting."""
        given = {k: v for k, v in flags.items() if v is not None}
        source: type[Settings] = cls
        if config is not None:
            if not Path(config).is_file():
                raise SettingsError(f"cannot read settings file {config}")
            source = type(cls.__name__, (cls,), {"model_config": {**cls.model_config,
                                                                  "toml_file": Path(config)}})
        try:
            return cls.model_validate(source(**given).model_dump())
        except ValidationError as exc:
            raise SettingsError(_describe(exc)) from None
        except ValueError as exc:  # the TOML file does not parse
            raise SettingsError(f"settings file {config}: {exc}") from None

    def teleop_config(self) -> TeleopConfig:
        return TeleopConfig(mapping=PadMapping(**self.pad.model_dump()), **self.teleop.model_dump())

    @property
    def recordings_dir(self) -> Path | None:
        """Where recordings go: inside the state directory, when recording is on."""
        if self.state_dir is None or not self.recording.enabled:
            return None
        return self.state_dir / RECORDINGS_DIR

    def public(self) -> dict:
        """The effective settings as JSON, tokens masked (GET /settings)."""
        return self.model_dump(mode="json")


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False, include_input=False):
        where = ".".join(str(p) for p in err.get("loc", ()))
        msg = err.get("msg", "invalid").removeprefix("Value error, ")
        parts.append(f"{where}: {msg}" if where else msg)
    return "settings: " + "; ".join(parts)
