"""rig.toml schema (pydantic v2) and loader with file/line/key-path error messages."""
from __future__ import annotations

import difflib
import math
import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, PrivateAttr, ValidationError, model_validator

from rig.base import Section
from rig.cfg_hal import BoardsSection
from rig.cfg_ident import IdentificationSection
from rig.cfg_sim import SimSection
from rig.errors import UserError

Vec3 = tuple[float, float, float]
DOF_NAMES = ("u", "v", "w", "alpha", "beta", "gamma")


class ConfigError(UserError):
    """rig.toml could not be read or does not match the schema."""


class PlatformSection(Section):
    """Joint geometry: a radius/angle generator, or explicit joint coordinates (m) in base/top frames."""

    base_radius_m: float = Field(1.0, gt=0, description="radius of the base joint circle, m")
    top_radius_m: float = Field(0.6, gt=0, description="radius of the top joint circle, m")
    base_half_spacing_rad: float = Field(0.2618, ge=0, lt=math.pi / 3, description="half angle between the two joints of a base pair, rad")
    top_half_spacing_rad: float = Field(0.1745, ge=0, lt=math.pi / 3, description="half angle between the two joints of a top pair, rad")
    base_joints_m: tuple[Vec3, Vec3, Vec3, Vec3, Vec3, Vec3] | None = Field(None, description="explicit base joints b_i (base frame), m")
    top_joints_m: tuple[Vec3, Vec3, Vec3, Vec3, Vec3, Vec3] | None = Field(None, description="explicit top joints p_i (top frame), m")

    @model_validator(mode="after")
    def _both_or_neither(self):
        if (self.base_joints_m is None) != (self.top_joints_m is None):
            raise ValueError("give both base_joints_m and top_joints_m, or neither")
        return self


class PayloadSection(Section):
    """Moving mass: top plate plus payload, as one rigid body."""

    mass_kg: float = Field(250.0, gt=0, le=5000, description="moving mass, kg")
    inertia_kg_m2: Vec3 = Field((60.0, 60.0, 90.0), description="principal inertia about the centre of mass (x, y, z), kg m^2")
    com_height_m: float = Field(0.0, ge=-1, le=2, description="centre of mass above the top joint plane, m")


class CylindersSection(Section):
    """The six identical single-rod cylinders, their LVDT/ADC and valve/DAC calibration."""

    retracted_length_m: float = Field(1.10, gt=0, description="joint-to-joint length at zero stroke, m")
    stroke_m: float = Field(0.30, gt=0, le=2, description="usable stroke, m")
    valve_limit_v: float = Field(10.0, gt=0, le=10, description="largest valve command magnitude, V")
    k_ksv_expansion_n_per_v: float = Field(878.8, gt=0, description="K*Ksv expanding (Eq. 16), N/V")
    k_ksv_retraction_n_per_v: float = Field(630.3, gt=0, description="K*Ksv retracting (Eq. 16), N/V")
    adc_bits: int = Field(12, ge=8, le=24, description="LVDT ADC resolution, bits")
    lvdt_m_at_zero_counts: float = Field(-0.015, description="stroke position read at ADC count 0, m")
    lvdt_m_at_full_scale: float = Field(0.315, description="stroke position at the top of the ADC range (2**adc_bits counts), m")
    dac_bits: int = Field(12, ge=8, le=24, description="valve DAC resolution, bits")
    dac_v_at_zero_counts: float = Field(-10.0, description="valve voltage at DAC count 0, V")
    dac_v_at_full_scale: float = Field(10.0, description="valve voltage at the top of the DAC range (2**dac_bits counts), V")

    @property
    def max_length_m(self) -> float:
        return self.retracted_length_m + self.stroke_m

    @property
    def mid_length_m(self) -> float:
        return self.retracted_length_m + 0.5 * self.stroke_m

    @model_validator(mode="after")
    def _calibration_covers_stroke(self):
        if not (self.lvdt_m_at_zero_counts < 0 <= self.stroke_m < self.lvdt_m_at_full_scale):
            raise ValueError("LVDT calibration must read beyond both stroke ends: lvdt_m_at_zero_counts < 0 and lvdt_m_at_full_scale > stroke_m")
        if not (self.dac_v_at_zero_counts <= -self.valve_limit_v and self.dac_v_at_full_scale >= self.valve_limit_v):
            raise ValueError("DAC range must cover +-valve_limit_v")
        return self


class GainPair(Section):
    """A switching gain: value 1 when the switching product is positive, value 2 when negative (Eq. 24)."""

    alpha: tuple[float, float] = Field((-25.0, 17.0), description="psi_a (alpha_1, alpha_2), V/m")
    beta: tuple[float, float] = Field((-1.5, 3.0), description="psi_b (beta_1, beta_2), V/(m/s)")
    gamma: tuple[float, float] = Field((-0.2, 0.2), description="psi_gamma (gamma_1, gamma_2), V/(m/s^2)")


class SmcCylinder(Section):
    """Sliding mode parameters of one cylinder, one gain set per motion direction."""

    c_per_s: float = Field(20.0, gt=0, description="sliding surface slope c_j, 1/s")
    m1_v: float = Field(-0.010, description="psi_f constant part M1, V")
    m2_v_per_m: float = Field(-2.0, description="psi_f error part M2, V/m")
    expansion: GainPair = GainPair()
    retraction: GainPair = GainPair()


class SmcSection(Section):
    """Sliding mode controller (paper Eqs. 22-24)."""

    boundary_layer_m_per_s: float = Field(0.0, ge=0, description="phi of sat(s/phi) instead of sign(s); 0 = pure switching, m/s")
    direction_hysteresis_m_per_s: float = Field(0.002, ge=0, description="desired-velocity band around zero that keeps the previous gain set, m/s")
    friction_comp_v: float = Field(0.0, ge=0, le=2, description="Coulomb friction feedforward F_c / (K Ksv) on the sign of the desired velocity, V (0 = off)")
    friction_comp_velocity_m_per_s: float = Field(0.005, gt=0, description="desired speed at which the friction feedforward reaches 76 % (tanh scale), m/s")
    cylinder: tuple[SmcCylinder, SmcCylinder, SmcCylinder, SmcCylinder, SmcCylinder, SmcCylinder] = (SmcCylinder(),) * 6


class PidSection(Section):
    """PID baseline acting on the cylinder position error."""

    kp_v_per_m: float = Field(25.0, ge=0)
    ki_v_per_m_s: float = Field(0.0, ge=0)
    kd_v_s_per_m: float = Field(0.0, ge=0)
    feedforward_v_s_per_m: float = Field(0.0, ge=0, description="desired-velocity feedforward, V/(m/s)")


class ControllerSection(Section):
    """Loop rate and control law."""

    rate_hz: float = Field(100.0, ge=1, le=2000, description="control rate, Hz")
    law: Literal["smc", "p", "pid"] = Field("smc", description="control law in the cylinder loops")
    kp_v_per_m: float = Field(25.0, gt=0, description="P controller gain (identification, Eq. 19), V/m")
    smc: SmcSection = SmcSection()
    pid: PidSection = PidSection()
    realtime: bool = Field(True, description="try SCHED_FIFO, mlockall, CPU affinity (best effort)")
    cpu: int = Field(-1, ge=-1, description="CPU to pin the loop to; -1 = last CPU")


class TrajectorySection(Section):
    """Desired platform pose over time (u, v, w in m; alpha, beta, gamma in rad, from home)."""

    kind: Literal["demo", "hold", "sine", "steps", "multisine", "file"] = "demo"
    duration_s: float = Field(8.0, gt=0, description="trajectory length, s")
    amplitude: tuple[float, float, float, float, float, float] = Field((0.0, 0.0, 0.03, 0.0, 0.0, 0.0), description="per DOF amplitude, m / rad")
    frequency_hz: tuple[float, float, float, float, float, float] = Field((0.5,) * 6, description="per DOF frequency (sine) or top frequency (multisine), Hz")
    step_time_s: float = Field(2.0, gt=0, description="dwell between smoothed steps, s")
    ramp_s: float = Field(1.0, ge=0, description="fade-in / fade-out time, s")
    seed: int = Field(1, description="multisine phases")
    file: str = Field("", description="pose CSV (t + 6 DOF), relative to the config file")


class SafetySection(Section):
    """Supervisor limits."""

    stroke_margin_m: float = Field(0.01, ge=0, description="soft limit inside each stroke end, m")
    velocity_limit_m_per_s: float = Field(0.30, gt=0, description="largest cylinder speed, m/s")
    acceleration_limit_m_per_s2: float = Field(6.0, gt=0, description="largest desired cylinder acceleration, m/s^2")
    comms_miss_limit: int = Field(3, ge=1, description="consecutive missed ticks of one board before FAULT")
    startup_miss_limit: int = Field(50, ge=1, description="INIT ticks without fresh feedback from every board in one tick before a COMMS FAULT (the run never starts)")
    watchdog_timeout_s: float = Field(0.03, gt=0, le=1, description="board watchdog: outputs to zero without a valid command, s")
    lvdt_jump_m: float = Field(0.02, gt=0, description="largest plausible position change in one tick, m")
    lvdt_frozen_ticks: int = Field(200, ge=10, description="identical raw counts for this many ticks while commanded hard -> FAULT")
    lvdt_frozen_travel_m: float = Field(0.02, gt=0, description="rod travel the commands imply while the LVDT reading stays identical -> FAULT, m")
    valve_speed_m_per_s_per_v: float = Field(0.3, gt=0, description="lower bound of the rod speed per volt of valve command (K Ksv / C_TL is about 0.44), m/s/V")
    valve_breakaway_v: float = Field(0.15, ge=0, description="command below which a rod may stand still (friction, dead-band), V")
    home_speed_m_per_s: float = Field(0.05, gt=0, description="cylinder speed of the stop move home, m/s")


class LoggingSection(Section):
    """Run logs and console output."""

    dir: str = Field("runs", description="run log directory (relative to the working directory)")
    raw_traffic: bool = Field(False, description="record every frame on the wire")
    level: Literal["debug", "info", "warning", "error"] = "info"


class RigConfig(Section):
    """The whole rig.toml."""

    name: str = Field("rig", description="rig name in logs")
    platform: PlatformSection = PlatformSection()
    payload: PayloadSection = PayloadSection()
    cylinders: CylindersSection = CylindersSection()
    boards: BoardsSection = BoardsSection()
    controller: ControllerSection = ControllerSection()
    trajectory: TrajectorySection = TrajectorySection()
    safety: SafetySection = SafetySection()
    identification: IdentificationSection = IdentificationSection()
    logging: LoggingSection = LoggingSection()
    sim: SimSection = SimSection()

    _source: str = PrivateAttr("<defaults>")
    _raw: dict = PrivateAttr(default_factory=dict)

    @property
    def source(self) -> str:
        return self._source

    @property
    def raw(self) -> dict:
        """The TOML table as read (for the run log metadata)."""
        return self._raw

    @property
    def config_dir(self) -> Path:
        return Path(self._source).parent if self._source != "<defaults>" else Path.cwd()

    @property
    def period_s(self) -> float:
        return 1.0 / self.controller.rate_hz

    @model_validator(mode="after")
    def _margins_fit_stroke(self):
        if 2 * self.safety.stroke_margin_m >= self.cylinders.stroke_m:
            raise ValueError("safety.stroke_margin_m leaves no usable stroke")
        return self


def load_config(path: str | Path) -> RigConfig:
    """Read and validate a rig.toml; raise ConfigError naming file, line and key path."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory, not a config file (give a rig.toml, e.g. config/sim.toml)")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config: {exc.strerror or exc}") from None
    return parse_config(decode_config_text(data, path), str(path))


def decode_config_text(data: bytes, path: Path) -> str:
    """The text of a config file, refusing what cannot be TOML: binary data, other encodings, nothing at all."""
    if b"\x00" in data:
        raise ConfigError(f"{path}: is a binary file, not a TOML config (it contains NUL bytes)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ConfigError(f"{path}:{line}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                          "a rig.toml must be UTF-8 TOML") from None
    if not text.strip():
        raise ConfigError(f"{path}: is empty; a rig.toml needs at least its sections (see config/sim.toml)")
    return text


def parse_config(text: str, origin: str = "<string>", overrides: dict | None = None) -> RigConfig:
    """Validate TOML text; `overrides` (nested dict) is merged on top before validation."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: TOML syntax error: {exc}") from None
    if overrides:
        data = merge_tables(data, overrides)
    return config_from_dict(data, origin, text)


def config_from_dict(data: dict, origin: str = "<dict>", text: str = "") -> RigConfig:
    try:
        cfg = RigConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, origin, text)) from None
    cfg._source = origin
    cfg._raw = data
    return cfg


def merge_tables(base: dict, top: dict) -> dict:
    """Deep merge of TOML tables; `top` wins."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def format_validation_error(exc: ValidationError, origin: str, text: str = "") -> str:
    lines = [f"{origin}: invalid configuration ({exc.error_count()} problem{'s' if exc.error_count() > 1 else ''}):"]
    for err in exc.errors(include_url=False):
        loc = tuple(err["loc"])
        where = dotted(loc)
        line_no = key_line(text, loc) if text else None
        prefix = f"  {origin}:{line_no}: " if line_no else "  "
        if err["type"] == "extra_forbidden":
            hint = did_you_mean(loc)
            lines.append(f"{prefix}{where}: unknown key{hint}")
        elif err["type"] == "missing":
            lines.append(f"{prefix}{where}: required key is missing")
        elif isinstance(err.get("input"), dict):
            lines.append(f"{prefix}{where}: {err['msg']}")
        else:
            lines.append(f"{prefix}{where} = {err.get('input')!r}: {err['msg']}{field_hint(loc)}")
    return "\n".join(lines)


def dotted(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<top level>"


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The pydantic model class that holds the last element of loc."""
    model: Any = RigConfig
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part) if isinstance(model, type) and issubclass(model, BaseModel) else None
        if field is None:
            return None
        model = _unwrap_model(field.annotation)
        if model is None:
            return None
    return model


def _unwrap_model(annotation) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _unwrap_model(arg)
        if found is not None:
            return found
    return None


def did_you_mean(loc: tuple) -> str:
    model = _model_at(loc)
    if model is None:
        return ""
    names = list(model.model_fields)
    close = difflib.get_close_matches(str(loc[-1]), names, n=1, cutoff=0.5)
    if close:
        return f"; did you mean '{close[0]}'?"
    return f"; allowed keys: {', '.join(names)}"


def field_hint(loc: tuple) -> str:
    model = _model_at(loc)
    name = next((p for p in reversed(loc) if isinstance(p, str)), None)
    if model is None or name not in model.model_fields:
        return ""
    field = model.model_fields[name]
    desc = field.description
    return f" (expected: {desc})" if desc else ""


_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\.\"']+)\s*=")


def key_line(text: str, loc: tuple) -> int | None:
    """Best-effort line number of the key at loc in the TOML text (1-based)."""
    want = [p for p in loc if isinstance(p, str)]
    table: list[str] = []
    best = None
    for number, line in enumerate(text.splitlines(), start=1):
        header = _HEADER.match(line)
        if header:
            table = [k.strip().strip('"') for k in header.group(2).split(".")]
            if table == want[: len(table)] and len(table) == len(want):
                best = number
            continue
        key = _KEY.match(line)
        if key:
            path = table + [k.strip().strip('"') for k in key.group(1).split(".")]
            if path == want:
                return number
            if best is None and path == want[: len(path)] and len(path) < len(want):
                best = number
    return best
