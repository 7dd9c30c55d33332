"""The rig configuration (``config/cdli.toml``) as typed, validated dataclasses.

Every error names the file, the key and the reason, so a malformed or
inconsistent configuration stops the stack before anything moves.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields, replace
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np

from .kinematics.geometry import cable_vectors, wrench_matrix
from .kinematics.workspace import closure_margin

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_CONFIG = CONFIG_DIR / "cdli.toml"
CABLES_PER_PLATFORM = 8
# ISO 11898-1 nominal bit rates end at 1 Mbit/s; FD data phases of common adapters
# (PEAK, Kvaser, SocketCAN controllers) at 8-12 Mbit/s.
NOMINAL_BITRATE_RANGE = (10_000, 1_000_000)
MAX_DATA_BITRATE = 12_000_000
PLATFORM_NAMES = ("left", "right")


def platform_side(name: str) -> str:
    """The letter naming a platform in the DBC's signals and the logs' columns ("left": L)."""
    return name[0].upper()


SIDES = tuple(map(platform_side, PLATFORM_NAMES))  # the platforms' letters, in platform order


def cable_label(index: int) -> str:
    """The name of cable ``index`` of both platforms' cables in order (0 -> "L1", 8 -> "R1")."""
    return f"{SIDES[index // CABLES_PER_PLATFORM]}{index % CABLES_PER_PLATFORM + 1}"


class ConfigError(ValueError):
    """A configuration problem: ``file: [key] reason``."""

    def __init__(self, path: Path | str, key: str, reason: str):
        super().__init__(f"{path}: [{key}] {reason}")
        self.path, self.key, self.reason = str(path), key, reason


class _Table:
    """Typed access to one TOML table, with errors that name file and key."""

    def __init__(self, data: dict[str, Any], path: Path, prefix: str):
        self.data, self.path, self.prefix = data, path, prefix

    def _key(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, reason: str) -> ConfigError:
        return ConfigError(self.path, self._key(key), reason)

    def table(self, key: str) -> _Table:
        value = self.data.get(key)
        if not isinstance(value, dict):
            raise self.error(key, "missing table" if value is None else "must be a table")
        return _Table(value, self.path, self._key(key))

    def number(self, key: str, low: float | None = None, high: float | None = None, default: float | None = None) -> float:
        value = self.data.get(key, default)
        if value is None:
            raise self.error(key, "missing")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"must be a number, got {value!r}")
        value = float(value)
        if not np.isfinite(value):
            raise self.error(key, "must be finite")
        if low is not None and value < low:
            raise self.error(key, f"must be >= {low}, got {value}")
        if high is not None and value > high:
            raise self.error(key, f"must be <= {high}, got {value}")
        return value

    def integer(self, key: str, low: int | None = None, high: int | None = None, default: int | None = None) -> int:
        value = self.data.get(key, default)
        if value is None:
            raise self.error(key, "missing")
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {value!r}")
        return int(self.number(key, low, high, default))

    def array(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        value = self.data.get(key)
        if value is None:
            raise self.error(key, "missing")
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise self.error(key, "must be an array of numbers") from None
        if arr.shape != shape:
            raise self.error(key, f"must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise self.error(key, "must be finite")
        return arr


@dataclass(frozen=True)
class PlatformConfig:
    """One foot platform: its 8 cables (numbered 1-8) and home pose."""

    name: str
    anchors: np.ndarray  # (8, 3) frame anchor points P_m, m
    attachments: np.ndarray  # (8, 3) attachment points in the platform frame, m
    home: np.ndarray  # (6,) pose [x, y, z, rx, ry, rz]

    @property
    def side(self) -> str:
        return platform_side(self.name)


@dataclass(frozen=True)
class BodyConfig:
    """The moving platform's rigid body, which the impedance law scales its
    gains by (section II) and the simulator integrates."""

    mass_kg: float
    inertia_kg_m2: np.ndarray  # (3, 3) about the platform origin, platform axes


@dataclass(frozen=True)
class TensionLimits:
    """Cable tension bounds of the OTD (lower <= t <= upper) and its reference
    t_ref (min |t - t_ref|^2); a released cable is held at the minimum."""

    min_n: float
    max_n: float
    reference_n: float


@dataclass(frozen=True)
class BusConfig:
    """The CAN bus the schedule must fit on (``cdli-hil bus-load``, ``run``)."""

    bitrate: int  # nominal (arbitration) bit rate, bit/s
    fd: bool  # CAN FD controller and bus
    data_bitrate: int  # CAN FD data phase bit rate (bit-rate switch); used only with fd
    load_limit: float  # largest worst-case share of bus time a schedule may take


@dataclass(frozen=True)
class ControlConfig:
    """The control loop's period (Fig. 1, one pass per period) and how long a
    cycle waits for the rig's frames, in real time and in lock-step."""

    rate_hz: float
    deadline_fraction: float  # share of the period the controller waits for frames
    lockstep_timeout_s: float  # wall-clock limit for one lock-step exchange

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class DkpConfig:
    """Stopping rules of the DKP solver (Fig. 1, pose from cable lengths) and
    the residual a pose must meet to count as measured."""

    max_iterations: int
    step_tolerance: float  # m or rad
    residual_limit_m: float  # RMS length residual that a valid pose must meet


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model of the pose estimator (constant-jerk Kalman filter), whose
    derivatives drive the impedance law and IETA's extrapolations (eqs 6, 9)."""

    jerk_noise_translation: float  # white-noise jerk-rate variance, (m/s^4)^2 s
    jerk_noise_rotation: float
    measurement_std_m: float
    measurement_std_rad: float


@dataclass(frozen=True)
class ImpedanceConfig:
    """Closed-loop natural frequencies and damping ratios: the stiffness and
    damping follow from the platform's mass and inertia (K = M w^2, D = 2 z M w)."""

    translation_natural_hz: float
    translation_damping_ratio: float
    rotation_natural_hz: float
    rotation_damping_ratio: float


@dataclass(frozen=True)
class InterferenceConfig:
    """Cable interference management (sections III-IV): the contact distance
    eps_e of eq. (5), the distance eps_r and horizon within which IETA (eqs
    6-11) acts, the tension smoothing and Fig. 3's workspace margin."""

    eps_e_m: float  # effective cable radius, eq. (5)
    eps_r_m: float  # distance below which IETA is computed
    horizon_steps: int  # IETA acted on below this many steps
    ieta_enabled: bool  # predict releases and smooth tensions (section IV)
    ieta_method: str  # "distance" (eq. 6, n = 2), "quartic" or "sextic" (eq. 11, n = 2 or 3)
    max_tension_rate_n_s: float  # the relative maximum tension variation, per second
    elastic_penalty: float  # weight of the equilibrium slack |s|^2 against |t - t_ref|^2
    slack_tolerance_n: float  # equilibrium slack above which a release ramp yields
    release_margin_force_n: float  # a release must leave this much wrench capacity each way (Fig. 3, step 1)
    release_margin_moment_nm: float


IETA_METHODS = ("distance", "quartic", "sextic")
OTD_SOLVERS = ("daqp", "osqp")  # the QP solvers cdli_hil.control.otd sets up


@dataclass(frozen=True)
class OtdConfig:
    solver: str = "daqp"  # the OTD's QP solver: DAQP's exact active set, or OSQP's ADMM (the former default)


@dataclass(frozen=True)
class SafetyConfig:
    """The watchdog's limits: how many cycles of each fault trip the safe state,
    and the pose limits (docs/safety.md)."""

    missing_frames_trip: int  # consecutive cycles without a node's frame
    brake_confirm_cycles: int  # after a trip, cycles to wait for all brakes to report engaged
    otd_failures_trip: int  # consecutive cycles without a tension solution (setpoints held meanwhile)
    overrun_cycles_trip: int  # real time: one cycle overrunning this many periods trips
    tension_deviation_n: float  # measured tension this far from its setpoint ...
    tension_deviation_cycles: int  # ... this many cycles in a row: cable break, slack or winch fault
    heartbeat_timeout_s: float  # a node silent this long is lost
    max_speed_m_s: float  # DKP poses moving faster than this jumped
    max_angular_speed_rad_s: float
    safe_box_low: np.ndarray  # (6,) pose offsets from home the platform must stay above
    safe_box_high: np.ndarray  # (6,)
    pose_prediction_limit_m: float  # DKP's centre this far from the dynamics' prediction is implausible
    wrench_frozen_cycles: int  # this many bit-identical wrench readings in a row, the platform moving: frozen


@dataclass(frozen=True)
class FirmwareConfig:
    """The simulated prototype (``firmware_sim``): physics step, winch drives,
    sensors and their noise, and the winches' own setpoint timeout."""

    physics_dt_s: float
    setpoint_timeout_s: float  # a winch brakes when no valid setpoint came for this long
    winch_natural_hz: float
    winch_damping_ratio: float
    winch_latency_s: float
    winch_max_tension_n: float
    encoder_resolution_m: float
    force_noise_n: float
    torque_noise_nm: float
    force_range_n: float
    torque_range_nm: float
    seed: int


@dataclass(frozen=True)
class GaitParams:
    """Normal-gait parameters (``[walker]`` of the config): the walker, the
    stride's timing and shape, and the ground-reaction force profile in body
    weights."""

    walker_mass_kg: float
    cadence_steps_per_min: float
    speed_m_s: float
    stance_fraction: float
    swing_height_m: float
    heel_strike_pitch_rad: float
    toe_off_pitch_rad: float
    lateral_sway_m: float
    harmonics: int
    ramp_s: float
    vertical_peak_bw: float
    vertical_valley_bw: float
    anteroposterior_peak_bw: float
    mediolateral_peak_bw: float
    cop_heel_m: float
    cop_toe_m: float
    sole_height_m: float

    @property
    def stride_s(self) -> float:
        return 120.0 / self.cadence_steps_per_min

    @property
    def stance_excursion_m(self) -> float:
        """Distance the platform carries the foot backwards during stance."""
        return self.speed_m_s * self.stance_fraction * self.stride_s


@dataclass(frozen=True)
class TrialConfig:
    """The length of a trial (``simulate``, ``run``)."""

    duration_s: float


@dataclass(frozen=True)
class Config:
    """The whole validated configuration: where it was read from, the DBC the
    bus speaks, and one section per concern, each checked against the others
    (the rate against the physics step, the DBC's presence, wrench closure at
    both home poses). Frozen: ``with_rate`` and ``with_duration`` return
    checked copies, for the command-line overrides."""

    path: Path
    dbc_path: Path
    bus: BusConfig
    platforms: tuple[PlatformConfig, PlatformConfig]
    body: BodyConfig
    tension: TensionLimits
    control: ControlConfig
    dkp: DkpConfig
    estimator: EstimatorConfig
    impedance: ImpedanceConfig
    interference: InterferenceConfig
    safety: SafetyConfig
    firmware: FirmwareConfig
    gait: GaitParams
    trial: TrialConfig
    rig_driver: str = "dbc"  # the rig implementation, by its name in the cdli_hil.rig entry points
    otd: OtdConfig = OtdConfig()

    def with_rate(self, rate_hz: float) -> Config:
        rate_hz = _check_rate(self.path, rate_hz)
        _check_physics_step(self.path, 1.0 / rate_hz, self.firmware.physics_dt_s)
        return replace(self, control=replace(self.control, rate_hz=rate_hz))

    def with_duration(self, duration_s: float) -> Config:
        if not duration_s > 0:
            raise ConfigError(self.path, "trial.duration_s", f"must be > 0, got {duration_s}")
        return replace(self, trial=TrialConfig(duration_s))


def _check_rate(path: Path, rate_hz: float) -> float:
    if not 1.0 <= rate_hz <= 1000.0:
        raise ConfigError(path, "control.rate_hz", f"must be within 1..1000 Hz, got {rate_hz}")
    return float(rate_hz)


def _check_physics_step(path: Path, period_s: float, dt_s: float) -> None:
    steps = period_s / dt_s
    if dt_s <= 0 or abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
        raise ConfigError(path, "firmware.physics_dt_s", f"{dt_s} s must divide the control period {period_s} s")


def _plain(table: _Table, cls, **overrides):
    """Build a dataclass whose fields are plain numbers of ``table``."""
    values = {}
    for f in fields(cls):
        if f.name in overrides:
            values[f.name] = overrides[f.name]
        elif f.type in ("int", int):
            values[f.name] = table.integer(f.name, low=0)
        else:
            values[f.name] = table.number(f.name)
    return cls(**values)


def load_config(path: Path | str = DEFAULT_CONFIG) -> Config:
    """Read and validate a configuration file; raises :class:`ConfigError`."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(path, "-", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "-", f"malformed TOML: {exc}") from None
    root = _Table(raw, path, "")

    platforms = []
    for name in PLATFORM_NAMES:
        t = root.table("platform").table(name)
        platform = PlatformConfig(
            name=name,
            anchors=t.array("anchors", (CABLES_PER_PLATFORM, 3)),
            attachments=t.array("attachments", (CABLES_PER_PLATFORM, 3)),
            home=t.array("home", (6,)),
        )
        r, _, units = cable_vectors(platform.home, platform.anchors, platform.attachments)
        closure = closure_margin(wrench_matrix(r, units))
        if not closure.closed:
            raise t.error("anchors", f"no wrench closure at the home pose (margin {closure.margin:.3g}, "
                                     f"smallest singular value {closure.sigma_min:.3g}): the cables cannot hold the platform")
        platforms.append(platform)

    body_t = root.table("body")
    body = BodyConfig(body_t.number("mass_kg", low=0.1), body_t.array("inertia_kg_m2", (3, 3)))
    if not np.allclose(body.inertia_kg_m2, body.inertia_kg_m2.T) or np.any(np.linalg.eigvalsh(body.inertia_kg_m2) <= 0):
        raise body_t.error("inertia_kg_m2", "must be symmetric positive definite")

    tens_t = root.table("tension")
    tension = _plain(tens_t, TensionLimits)
    if not 0 <= tension.min_n < tension.max_n:
        raise tens_t.error("max_n", f"limits out of order: need 0 <= min_n < max_n, got {tension.min_n} and {tension.max_n}")
    if not tension.min_n <= tension.reference_n <= tension.max_n:
        raise tens_t.error("reference_n", "must lie within [min_n, max_n]")

    ctrl_t = root.table("control")
    control = ControlConfig(
        rate_hz=_check_rate(path, ctrl_t.number("rate_hz")),
        deadline_fraction=ctrl_t.number("deadline_fraction", low=0.05, high=1.0),
        lockstep_timeout_s=ctrl_t.number("lockstep_timeout_s", low=0.01),
    )
    bus_t = root.table("bus")
    dbc_name = bus_t.data.get("dbc")
    if not isinstance(dbc_name, str):
        raise ConfigError(path, "bus.dbc", "must be a file name")
    dbc_path = (path.parent / dbc_name).resolve()
    if not dbc_path.is_file():
        raise ConfigError(path, "bus.dbc", f"DBC file {dbc_path} not found")
    bus = _bus(bus_t)

    firmware = _plain(root.table("firmware"), FirmwareConfig)
    _check_physics_step(path, control.period_s, firmware.physics_dt_s)

    return Config(
        path=path,
        dbc_path=dbc_path,
        bus=bus,
        platforms=tuple(platforms),
        body=body,
        tension=tension,
        control=control,
        dkp=_plain(root.table("dkp"), DkpConfig),
        estimator=_plain(root.table("estimator"), EstimatorConfig),
        impedance=_plain(root.table("impedance"), ImpedanceConfig),
        interference=_interference(root.table("interference")),
        safety=_safety(root.table("safety")),
        firmware=firmware,
        gait=_gait(root.table("walker")),
        trial=_plain(root.table("trial"), TrialConfig),
        rig_driver=_rig_driver(root),
        otd=_otd(root),
    )


def _bus(t: _Table) -> BusConfig:
    """The bit rates and the load limit; absent keys mean a classic 1 Mbit/s bus
    and the 70 % limit."""
    bitrate = t.integer("bitrate", *NOMINAL_BITRATE_RANGE, default=1_000_000)
    fd = t.data.get("fd", False)
    if not isinstance(fd, bool):
        raise t.error("fd", f"must be true or false, got {fd!r}")
    data_bitrate = t.integer("data_bitrate", low=bitrate, high=MAX_DATA_BITRATE, default=bitrate)
    load_limit = t.number("load_limit", low=0.01, high=1.0, default=0.70)
    return BusConfig(bitrate=bitrate, fd=fd, data_bitrate=data_bitrate, load_limit=load_limit)


def _safety(t: _Table) -> SafetyConfig:
    box = {"safe_box_low": t.array("safe_box_low", (6,)), "safe_box_high": t.array("safe_box_high", (6,))}
    if not np.all(box["safe_box_low"] < 0) or not np.all(box["safe_box_high"] > 0):
        raise t.error("safe_box_low", "the safe box must contain the home pose (low < 0 < high on every axis)")
    if t.number("pose_prediction_limit_m") <= 0:
        raise t.error("pose_prediction_limit_m", "must be > 0")
    if t.integer("wrench_frozen_cycles") < 2:
        raise t.error("wrench_frozen_cycles", "must be >= 2 (one reading alone cannot repeat)")
    return _plain(t, SafetyConfig, **box)


def _interference(t: _Table) -> InterferenceConfig:
    enabled = t.data.get("ieta_enabled")
    if not isinstance(enabled, bool):
        raise t.error("ieta_enabled", f"must be true or false, got {enabled!r}")
    method = t.data.get("ieta_method")
    if method not in IETA_METHODS:
        raise t.error("ieta_method", f"must be one of {', '.join(IETA_METHODS)}, got {method!r}")
    return InterferenceConfig(
        eps_e_m=t.number("eps_e_m", low=0.0), eps_r_m=t.number("eps_r_m", low=0.0),
        horizon_steps=t.integer("horizon_steps", low=1), ieta_enabled=enabled, ieta_method=method,
        max_tension_rate_n_s=t.number("max_tension_rate_n_s", low=0.0), elastic_penalty=t.number("elastic_penalty", low=0.0),
        slack_tolerance_n=t.number("slack_tolerance_n", low=0.0),
        release_margin_force_n=t.number("release_margin_force_n", low=0.0),
        release_margin_moment_nm=t.number("release_margin_moment_nm", low=0.0),
    )


def _gait(t: _Table) -> GaitParams:
    values = {f.name: (t.integer(f.name, low=1) if f.type in ("int", int) else t.number(f.name)) for f in fields(GaitParams)}
    if not 0.3 <= values["stance_fraction"] <= 0.8:
        raise t.error("stance_fraction", "must be within 0.3..0.8")
    return GaitParams(**values)


def _otd(root: _Table) -> OtdConfig:
    """``[otd] solver``; DAQP when the table is absent."""
    table = root.data.get("otd", {})
    if not isinstance(table, dict):
        raise root.error("otd", "must be a table")
    solver = table.get("solver", OtdConfig.solver)
    if solver not in OTD_SOLVERS:
        raise root.error("otd.solver", f"must be one of {', '.join(OTD_SOLVERS)}, got {solver!r}")
    return OtdConfig(solver)


def _rig_driver(root: _Table) -> str:
    """``[rig] driver``: the name of an installed rig implementation (the
    ``cdli_hil.rig`` entry points; ``dbc`` when the table is absent)."""
    table = root.data.get("rig", {})
    if not isinstance(table, dict):
        raise root.error("rig", "must be a table")
    name = table.get("driver", "dbc")
    if not isinstance(name, str):
        raise root.error("rig.driver", f"must be a name, got {name!r}")
    installed = {e.name for e in entry_points(group="cdli_hil.rig")}
    if name not in installed:
        raise root.error("rig.driver", f"no rig driver '{name}' installed (entry-point group cdli_hil.rig; "
                                       f"installed: {', '.join(sorted(installed)) or 'none'})")
    return name
