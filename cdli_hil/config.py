"""The rig configuration (``config/cdli.toml``) as typed, validated dataclasses.

Every error names the file, the key and the reason, so a malformed or
inconsistent configuration stops the stack before anything moves.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import can
import can.typechecking
import numpy as np

from .kinematics.geometry import cable_vectors, wrench_matrix
from .kinematics.workspace import closure_margin
from .plugins import RIG, PluginError, entry_point
from .tomlfile import ConfigError, Key, check, check_keys, read_toml

_LOG = logging.getLogger(__name__)

# The repository's config/, which the package carries as its data (cdli_hil/defaults, a
# symlink to it in a checkout, the files themselves in a wheel): found wherever the package is.
CONFIG_DIR = Path(str(resources.files(__package__) / "defaults")).resolve()
MODEL_SAMPLE_S = 0.01  # the IETA model's poses at most this far apart (Config.model_stride)
MAX_GAIT_VARIABILITY = 0.1  # [walker] variability: above it a 3-sigma stride could run the gait's time backwards
DEFAULT_CONFIG = CONFIG_DIR / "cdli.toml"
FD_CONFIG = CONFIG_DIR / "cdli_fd.toml"  # the same rig on CAN FD, for rates the classic bus cannot carry
CABLES_PER_PLATFORM = 8
# ISO 11898-1 nominal bit rates end at 1 Mbit/s; FD data phases of common adapters
# (PEAK, Kvaser, SocketCAN controllers) at 8-12 Mbit/s.
NOMINAL_BITRATE_RANGE = (10_000, 1_000_000)
MAX_DATA_BITRATE = 12_000_000
PLATFORM_NAMES = ("left", "right")
# [bus.timing]'s keys: python-can's, as its config files and --timing take them (can.typechecking)
CLASSIC_TIMING_KEYS = tuple(can.typechecking.BitTimingDict.__annotations__)  # f_clock, brp, tseg1, tseg2, sjw, nof_samples
FD_TIMING_KEYS = tuple(can.typechecking.BitTimingFdDict.__annotations__)  # f_clock, nom_brp, ..., data_sjw
TIMING_KEYS = tuple(dict.fromkeys(CLASSIC_TIMING_KEYS + FD_TIMING_KEYS))


def platform_side(name: str) -> str:
    """The letter naming a platform in the DBC's signals and the logs' columns ("left": L)."""
    return name[0].upper()


SIDES = tuple(map(platform_side, PLATFORM_NAMES))  # the platforms' letters, in platform order


def cable_label(index: int) -> str:
    """The name of cable ``index`` of both platforms' cables in order (0 -> "L1", 8 -> "R1")."""
    return f"{SIDES[index // CABLES_PER_PLATFORM]}{index % CABLES_PER_PLATFORM + 1}"


def _num(low=None, high=None, above=False, default=None, unit=""):
    return Key("number", low, high, above, default=default, optional=default is not None, unit=unit)


def _pos(unit="", default=None):
    """A number > 0: limits, timeouts, resolutions, rates."""
    return _num(0, above=True, default=default, unit=unit)


def _int(low=1, high=None, default=None, optional=False):
    return Key("integer", low, high, default=default, optional=optional or default is not None)


def _arr(*shape):
    return Key("array", shape=shape)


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
    t_ref (min |t - t_ref|^2); a released cable is held at the minimum. The
    setpoints sent lead the OTD's tensions by ``setpoint_lead_s`` times their
    rate (0: sent as they are), for the winches' own lag."""

    min_n: float
    max_n: float
    reference_n: float
    setpoint_lead_s: float = 0.0


@dataclass(frozen=True)
class BusConfig:
    """The CAN bus the schedule must fit on (``cdli-hil bus-load``, ``run``)."""

    bitrate: int  # nominal (arbitration) bit rate, bit/s
    fd: bool  # CAN FD controller and bus
    data_bitrate: int  # CAN FD data phase bit rate (bit-rate switch); used only with fd
    load_limit: float  # largest worst-case share of bus time a schedule may take
    # [bus.timing]: the adapter's bit timing, python-can's timing= (PCAN and Kvaser in CAN FD mode need it)
    timing: can.BitTiming | can.BitTimingFd | None = None


@dataclass(frozen=True)
class ControlConfig:
    """The control loop's period (Fig. 1, one pass per period) and how long a
    cycle waits for the rig's frames, in real time and in lock-step."""

    rate_hz: float
    deadline_fraction: float  # share of the period the controller waits for frames
    lockstep_timeout_s: float  # wall-clock limit for one lock-step exchange
    # "prescribed": the platforms play the [walker] gait (section V); "haptic": Fig. 1's loop, the
    # walker's action wrench drives the admittance of [haptic] against a virtual environment
    mode: str = "prescribed"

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
    horizon_s: float  # IETA acted on below this time to the contact
    ieta_enabled: bool  # predict releases and smooth tensions (section IV)
    # "distance" (eq. 6, n = 2), "quartic" or "sextic" (eq. 11, n = 2 or 3), "model" (the rigid-body model's poses)
    ieta_method: str
    max_tension_rate_n_s: float  # the relative maximum tension variation, per second
    elastic_penalty: float  # weight of the equilibrium slack |s|^2 against |t - t_ref|^2
    slack_tolerance_n: float  # equilibrium slack above which equilibrium counts as given way (logged)
    release_ramp_rate_n_s: float  # the rate a committed release's ramp is planned with (at most max_tension_rate_n_s)
    commit_margin_s: float  # a release commits this much earlier than its ramp needs: the predictor's error, the winch's settling
    release_lapse_m: float  # a commitment lapses when its pair is this much farther apart than at the commit
    ramp_pause_slack_n: float  # a committed ramp pauses (never rising) while the last equilibrium slack exceeds this
    release_margin_force_n: np.ndarray  # (3,) a release must leave this much force capacity each way per axis (Fig. 3, step 1)
    release_margin_moment_nm: float  # and this much moment capacity
    # the predictors the log's ieta_<method> columns hold: "all" (section V's comparison) or "chosen"
    # (ieta_method's alone, the others NaN: the rest cost a real-time cycle time and act on nothing)
    log_predictors: str = "all"


IETA_METHODS = ("distance", "quartic", "sextic", "model", "stride")
LOG_PREDICTORS = ("all", "chosen")
CONTROL_MODES = ("prescribed", "haptic")


@dataclass(frozen=True)
class HapticConfig:
    """The haptic loop of Fig. 1 (``[control] mode = "haptic"``): the virtual
    mass-damper the action and reaction wrenches drive, per frame axis
    (:mod:`cdli_hil.control.admittance`), the virtual environment by name, the
    self-paced belt that recentres the walker (:mod:`cdli_hil.control.recentring`)
    and the one thing the controller knows of the walker, its body mass."""

    body_mass_kg: float  # entered by the operator
    virtual_mass_kg: np.ndarray  # (3,) x, y, z
    virtual_inertia_kg_m2: np.ndarray  # (3,) about the frame's x, y, z through the platform origin
    translation_damping_n_s_m: np.ndarray  # (3,)
    rotation_damping_n_m_s_rad: np.ndarray  # (3,)
    substep_s: float  # the admittance and the environment are stepped at most this far apart
    walking_filter_hz: float  # the belt's estimate of the walker: a low-pass of the platforms' mean x and its rate
    hold_load_n: float  # a contact carrying this much force holds the virtual body at the platform's own mass
    recentre_gain_per_s: float  # belt speed per metre the walker is ahead of the frame's centre
    belt_max_speed_m_s: float
    belt_max_accel_m_s2: float

    @property
    def mass(self) -> np.ndarray:
        """(6,) the virtual mass and inertia, axis by axis."""
        return np.concatenate((self.virtual_mass_kg, self.virtual_inertia_kg_m2))

    @property
    def damping(self) -> np.ndarray:
        """(6,) the virtual damping, axis by axis."""
        return np.concatenate((self.translation_damping_n_s_m, self.rotation_damping_n_m_s_rad))
OTD_SOLVERS = ("daqp", "osqp")  # the QP solvers cdli_hil.control.otd sets up
# [otd] elastic_norm: how the elastic OTD measures the equilibrium it gives up (cdli_hil.control.otd)
ELASTIC_NORMS = ("wrench", "gyration")


@dataclass(frozen=True)
class OtdConfig:
    solver: str = "daqp"  # the OTD's QP solver: DAQP's exact active set, or OSQP's ADMM (the former default)
    # "wrench": |W t - w| in N and N m alike; "gyration": each moment over the platform's radius
    # of gyration about its axis (the slack as the force that would move the platform as much)
    elastic_norm: str = "wrench"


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
    pretension_min_n: float  # a held cable reading less is slack: its brakes are not released
    heartbeat_timeout_s: float  # a node silent this long is lost
    max_speed_m_s: float  # DKP poses moving faster than this jumped
    max_angular_speed_rad_s: float
    safe_box_low: np.ndarray  # (6,) pose offsets from home the platform must stay above
    safe_box_high: np.ndarray  # (6,)
    gait_box_margin: np.ndarray  # (6,) a prescribed gait must stay this far inside the box: the platform's tracking error
    pose_prediction_limit_m: float  # DKP's centre this far from the dynamics' prediction is implausible
    released_length_limit_m: float  # a released cable's encoder this far from its fold at the DKP pose is implausible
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
    cable_radius_m: float  # two cables touch when their axes come within twice this (0: they pass through each other)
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
    # Stride-to-stride variability of the prescribed gait (:mod:`cdli_hil.control.gait`): the
    # coefficient of variation of each stride's time, length and step height (0: every stride alike),
    # drawn from ``seed``'s generator.
    variability: float = 0.0
    seed: int = 0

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


# -- [haptic]'s virtual environment (cdli_hil/environment): its engine, the feet and the objects --

ENVIRONMENTS = ("mujoco",)  # [haptic] environment: the engines cdli_hil.environment.make_environment builds


@dataclass(frozen=True)
class ContactLaw:
    """How hard a surface answers a foot (or the ball): a spring-damper at each
    contact point, normal to the surface, and Coulomb friction along it."""

    stiffness_n_m: float  # per contact point (a flat sole on a plane touches at 4)
    damping_n_s_m: float
    friction: float  # Coulomb coefficient


@dataclass(frozen=True)
class FootConfig:
    """The virtual foot each platform carries: a box standing on the platform's sole."""

    size_m: np.ndarray  # (3,) length, width, height
    sole_m: np.ndarray  # (3,) the sole's centre (the box's bottom face) in the platform frame


@dataclass(frozen=True)
class FloorConfig:
    """The treadmill's floor: a plane at ``height_m`` moving backward at the belt speed."""

    height_m: float
    contact: ContactLaw


@dataclass(frozen=True)
class BallConfig:
    """A ball to kick, resting on the floor at ``position_m`` (x, y) at the start."""

    enabled: bool
    radius_m: float
    mass_kg: float
    position_m: np.ndarray  # (2,)
    contact: ContactLaw


@dataclass(frozen=True)
class StepConfig:
    """A step: a box on the floor, its centre at ``position_m`` (x, y) at the start."""

    enabled: bool
    size_m: np.ndarray  # (3,) length, width, height
    position_m: np.ndarray  # (2,)
    contact: ContactLaw


@dataclass(frozen=True)
class EnvironmentConfig:
    """The virtual environment of Fig. 1 (``[haptic] environment`` and its tables):
    it answers the platforms' poses with the reaction wrench."""

    engine: str
    timestep_s: float  # the engine's step; it divides the control period
    foot: FootConfig
    floor: FloorConfig
    ball: BallConfig
    step: StepConfig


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
    environment: EnvironmentConfig
    rig_driver: str = "dbc"  # the rig implementation, by its name in the cdli_hil.rig entry points
    otd: OtdConfig = OtdConfig()
    haptic: HapticConfig | None = None  # [haptic]; None when the table is absent (prescribed mode only)

    @property
    def horizon_steps(self) -> int:
        """IETA's horizon in control steps at this rate (at least one)."""
        return max(1, round(self.interference.horizon_s * self.control.rate_hz))

    @property
    def model_stride(self) -> int:
        """Control steps between the IETA model's predicted poses: one at the
        paper's 100 Hz, and at higher rates as many as keep them MODEL_SAMPLE_S
        apart. A contact is found between two samples by interpolation either
        way, and the gait is smooth at that scale, while the horizon's every
        sample costs the cycle (200 steps at 1 kHz would be 10 times 100 Hz's)."""
        return max(1, int(MODEL_SAMPLE_S * self.control.rate_hz + 1e-9))  # floored: never further apart

    @property
    def model_samples(self) -> int:
        """The model's samples after the present one, covering the horizon."""
        return -(-self.horizon_steps // self.model_stride)

    def with_rate(self, rate_hz: float) -> Config:
        rate_hz = _check_rate(self.path, rate_hz)
        _check_physics_step(self.path, 1.0 / rate_hz, self.firmware.physics_dt_s)
        _check_duration(self.path, self.trial.duration_s, 1.0 / rate_hz)
        return replace(self, control=replace(self.control, rate_hz=rate_hz))

    def with_duration(self, duration_s: float) -> Config:
        _check_duration(self.path, duration_s, self.control.period_s)
        return replace(self, trial=TrialConfig(float(duration_s)))


_FLAG, _NAME = Key("flag"), Key("name")
_PLATFORM = {"home": _arr(6), "anchors": _arr(CABLES_PER_PLATFORM, 3), "attachments": _arr(CABLES_PER_PLATFORM, 3)}

def _contact_keys(stiffness: float, damping: float, friction: float) -> dict[str, Key]:
    return {"stiffness_n_m": _pos("N/m", stiffness), "damping_n_s_m": _num(0.0, default=damping, unit="N s/m"),
            "friction": _num(0.0, default=friction)}


# [haptic]'s virtual environment: every table optional, every key with its default. Its key of
# [haptic] (ENVIRONMENT_KEYS) joins that table's other keys; its own tables are [haptic.*].
ENVIRONMENT_KEYS = {"environment": Key("choice", choices=ENVIRONMENTS, default="mujoco", optional=True)}
ENVIRONMENT_SCHEMA: dict[str, dict[str, Key]] = {
    "haptic.mujoco": {"timestep_s": _pos("s", 0.001)},
    "haptic.foot": {"size_m": Key("array", shape=(3,), default=(0.26, 0.10, 0.08), optional=True),
                    "sole_m": Key("array", shape=(3,), default=(0.0, 0.0, 0.055), optional=True)},
    "haptic.floor": {"height_m": _num(default=0.555, unit="m"), **_contact_keys(5.0e4, 900.0, 0.8)},
    "haptic.ball": {"enabled": Key("flag", default=False, optional=True), "radius_m": _pos("m", 0.11),
                    "mass_kg": _pos("kg", 0.43), "position_m": Key("array", shape=(2,), default=(0.45, 0.15),
                                                                   optional=True),
                    **_contact_keys(2.0e4, 20.0, 0.8)},
    "haptic.step": {"enabled": Key("flag", default=False, optional=True),
                    "size_m": Key("array", shape=(3,), default=(0.4, 0.8, 0.15), optional=True),
                    "position_m": Key("array", shape=(2,), default=(1.0, 0.0), optional=True),
                    **_contact_keys(5.0e4, 250.0, 0.8)},
}
ENVIRONMENT_TABLES = frozenset({"haptic", *ENVIRONMENT_SCHEMA})

# Every table and key the file may hold, with what each may hold: anything else
# is refused by name. Tables absent from the file altogether: OPTIONAL_TABLES.
# Relations between keys (the tension order, the physics step dividing the
# period, wrench closure at home...) are checked where the sections are built.
SCHEMA: dict[str, dict[str, Key]] = {
    "bus": {"dbc": _NAME, "bitrate": _int(*NOMINAL_BITRATE_RANGE, default=1_000_000),
            "fd": Key("flag", default=False, optional=True),
            "data_bitrate": _int(NOMINAL_BITRATE_RANGE[0], MAX_DATA_BITRATE, optional=True),  # absent: the bitrate
            "load_limit": _num(0.01, 1.0, default=0.70)},
    # python-can's timing keys (can.BitTiming's, can.BitTimingFd's): which set is checked in _bus_timing
    "bus.timing": {key: _int(0 if key == "nof_samples" else 1, optional=True) for key in TIMING_KEYS},
    "rig": {"driver": Key("name", default="dbc", optional=True)},
    "control": {"rate_hz": _num(1.0, 1000.0, unit="Hz"), "deadline_fraction": _num(0.05, 1.0),
                "lockstep_timeout_s": _num(0.01, 60.0, unit="s"),
                "mode": Key("choice", choices=CONTROL_MODES, default=ControlConfig.mode, optional=True)},
    "tension": {"min_n": _num(0.0, unit="N"), "max_n": _pos("N"), "reference_n": _num(0.0, unit="N"),
                "setpoint_lead_s": Key("number", 0.0, 0.05, default=TensionLimits.setpoint_lead_s, optional=True,
                                       unit="s")},
    "body": {"mass_kg": _num(0.1, unit="kg"), "inertia_kg_m2": _arr(3, 3)},
    "dkp": {"max_iterations": _int(1, 10_000), "step_tolerance": _pos(), "residual_limit_m": _pos("m")},
    "estimator": {"jerk_noise_translation": _pos(), "jerk_noise_rotation": _pos(), "measurement_std_m": _pos("m"),
                  "measurement_std_rad": _pos("rad")},
    "impedance": {"translation_natural_hz": _pos("Hz"), "translation_damping_ratio": _pos(),
                  "rotation_natural_hz": _pos("Hz"), "rotation_damping_ratio": _pos()},
    "interference": {"eps_e_m": _num(0.0, unit="m"), "eps_r_m": _pos("m"), "horizon_s": _pos("s"),
                     "ieta_enabled": _FLAG, "ieta_method": Key("choice", choices=IETA_METHODS),
                     "max_tension_rate_n_s": _pos("N/s"), "elastic_penalty": _pos(),
                     "slack_tolerance_n": _num(0.0, unit="N"), "release_margin_force_n": _arr(3),
                     "release_margin_moment_nm": _num(0.0, unit="N m"), "commit_margin_s": _num(0.0, 1.0, unit="s"),
                     "release_ramp_rate_n_s": _pos("N/s"), "ramp_pause_slack_n": _pos("N"),
                     "release_lapse_m": _pos("m"),
                     "log_predictors": Key("choice", choices=LOG_PREDICTORS, default=InterferenceConfig.log_predictors,
                                           optional=True)},
    "otd": {"solver": Key("choice", choices=OTD_SOLVERS, default=OtdConfig.solver, optional=True),
            "elastic_norm": Key("choice", choices=ELASTIC_NORMS, default=OtdConfig.elastic_norm, optional=True)},
    "safety": {"missing_frames_trip": _int(1), "brake_confirm_cycles": _int(1), "otd_failures_trip": _int(1),
               "overrun_cycles_trip": _int(1), "tension_deviation_n": _pos("N"), "tension_deviation_cycles": _int(1),
               "pretension_min_n": _num(0.0, unit="N"), "heartbeat_timeout_s": _pos("s"), "max_speed_m_s": _pos("m/s"),
               "max_angular_speed_rad_s": _pos("rad/s"),
               "safe_box_low": _arr(6), "safe_box_high": _arr(6),
               "gait_box_margin": Key("array", shape=(6,), low=0.0, default=(0.01, 0.01, 0.01, 0.07, 0.07, 0.07),
                                      optional=True),
               "pose_prediction_limit_m": _pos("m"),
               "released_length_limit_m": _pos("m", 0.001), "wrench_frozen_cycles": _int(2)},  # one reading alone cannot repeat
    "firmware": {"physics_dt_s": _pos("s"), "setpoint_timeout_s": _pos("s"), "winch_natural_hz": _pos("Hz"),
                 "winch_damping_ratio": _pos(), "winch_latency_s": _num(0.0, unit="s"), "winch_max_tension_n": _pos("N"),
                 "encoder_resolution_m": _pos("m"), "cable_radius_m": _num(0.0, unit="m"), "force_noise_n": _num(0.0, unit="N"),
                 "torque_noise_nm": _num(0.0, unit="N m"), "force_range_n": _pos("N"), "torque_range_nm": _pos("N m"),
                 "seed": _int(0, 2**63 - 1)},
    "walker": {"walker_mass_kg": _pos("kg"), "cadence_steps_per_min": _pos("steps/min"), "speed_m_s": _num(0.0, unit="m/s"),
               "stance_fraction": _num(0.3, 0.8), "swing_height_m": _num(0.0, unit="m"),
               "heel_strike_pitch_rad": _num(-1.5, 1.5, unit="rad"), "toe_off_pitch_rad": _num(-1.5, 1.5, unit="rad"),
               "lateral_sway_m": _num(0.0, unit="m"), "harmonics": _int(1, 1000), "ramp_s": _num(0.0, unit="s"),
               "vertical_peak_bw": _num(0.0), "vertical_valley_bw": _num(0.0), "anteroposterior_peak_bw": _num(0.0),
               "mediolateral_peak_bw": _num(0.0), "cop_heel_m": _num(-1.0, 1.0, unit="m"),
               "cop_toe_m": _num(-1.0, 1.0, unit="m"), "sole_height_m": _num(0.0, unit="m"),
               "variability": Key("number", 0.0, MAX_GAIT_VARIABILITY, default=0.0, optional=True),
               "seed": Key("integer", 0, 2**63 - 1, default=0, optional=True)},
    "trial": {"duration_s": _pos("s")},
    "haptic": {**ENVIRONMENT_KEYS, "body_mass_kg": _num(20.0, 250.0, unit="kg"),
               "virtual_mass_kg": _arr(3), "virtual_inertia_kg_m2": _arr(3),
               "translation_damping_n_s_m": _arr(3), "rotation_damping_n_m_s_rad": _arr(3),
               "substep_s": _pos("s"), "walking_filter_hz": _pos("Hz"),
               "hold_load_n": _pos("N"),
               "recentre_gain_per_s": _num(0.0, unit="1/s"), "belt_max_speed_m_s": _pos("m/s"),
               "belt_max_accel_m_s2": _pos("m/s^2")},
    **{f"platform.{name}": _PLATFORM for name in PLATFORM_NAMES},
    **ENVIRONMENT_SCHEMA,
}
OPTIONAL_TABLES = frozenset({"rig", "otd", "bus.timing"}) | ENVIRONMENT_TABLES
INCLUDE_KEY = "include"  # top level: the config file this one is read on top of
# Top level: the simulator's own table (its walker), which only firmware_sim reads and
# checks; the controller accepts it and never looks inside (issue 26: it knows no gait).
SIMULATOR_TABLE = "simulator"


def _driver_table(raw: dict[str, Any]) -> list[str]:
    """Top level: a rig driver's own table, named as the driver (``[rig] driver = "cia402"``,
    ``[cia402]``), which the driver reads and checks; [] for the DBC's, which has none."""
    rig = raw.get("rig")
    driver = rig.get("driver") if isinstance(rig, dict) else None
    return [driver] if isinstance(driver, str) and driver and driver != "dbc" and driver not in SCHEMA else []


def _subtables(name: str) -> list[str]:
    """The tables directly inside table ``name`` ("" the root), by their own key."""
    depth = name.count(".") + 1 if name else 0
    return sorted({t.split(".")[depth] for t in SCHEMA if (not name or t.startswith(name + ".")) and t != name})


def _validated(raw: dict[str, Any], path: Path) -> dict[str, dict[str, Any]]:
    """Every table of :data:`SCHEMA`, its keys checked and defaults filled in;
    a table or key the schema does not know is refused."""
    def walk(table: dict[str, Any], name: str) -> None:
        prefix, known_tables = f"{name}." if name else "", _subtables(name)
        foreign = [SIMULATOR_TABLE, *_driver_table(raw)] if not name else []
        check_keys(path, table, [*sorted(SCHEMA.get(name, {})), *known_tables, *foreign], prefix)
        for key in known_tables:
            if key in table:
                if not isinstance(table[key], dict):
                    raise ConfigError(path, f"{prefix}{key}", f"must be a table, got {table[key]!r}")
                walk(table[key], f"{prefix}{key}")

    walk(raw, "")
    values = {}
    for name, keys in SCHEMA.items():
        table: Any = raw
        for part in name.split("."):
            table = table.get(part) if isinstance(table, dict) else None
        if table is None:
            if name not in OPTIONAL_TABLES:
                raise ConfigError(path, name, "missing table")
            if not all(spec.optional for spec in keys.values()):
                continue  # a table whose keys have no defaults is absent as a whole ([haptic])
            table = {}
        values[name] = {key: check(path, f"{name}.{key}", spec, table.get(key)) for key, spec in keys.items()}
    return values


def _check_rate(path: Path, rate_hz: float) -> float:
    if not 1.0 <= rate_hz <= 1000.0:
        raise ConfigError(path, "control.rate_hz", f"must be within 1..1000 Hz, got {rate_hz}")
    return float(rate_hz)


def _check_physics_step(path: Path, period_s: float, dt_s: float) -> None:
    steps = period_s / dt_s
    if dt_s <= 0 or abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
        raise ConfigError(path, "firmware.physics_dt_s", f"{dt_s} s must divide the control period {period_s} s")


def _check_duration(path: Path, duration_s: float, period_s: float) -> None:
    """A trial runs round(duration / period) cycles: at least one, and a finite number."""
    if not (np.isfinite(duration_s) and duration_s > 0 and round(duration_s / period_s) >= 1):
        raise ConfigError(path, "trial.duration_s", f"must be finite and give at least one control cycle "
                                                    f"(> {period_s / 2:g} s), got {duration_s}")


@dataclass(frozen=True)
class ConfigSource:
    """A config file's TOML with its ``include`` chain resolved: the merged
    tables, the file each value came from (by dotted key), and the files read,
    the config itself first."""

    raw: dict[str, Any]
    origins: dict[str, Path]
    files: tuple[Path, ...]


def _merge(base: dict, over: dict, origins: dict[str, Path], path: Path, prefix: str = "") -> None:
    """``over`` (read from ``path``) into ``base``: tables key by key, anything else replaced."""
    for key, value in over.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge(base[key], value, origins, path, f"{dotted}.")
        else:
            base[key] = value
            for stale in [k for k in origins if k.startswith(f"{dotted}.")]:
                del origins[stale]
            # a table the base has not: each of its keys is this file's (a path in it is relative to it)
            origins.update({leaf: path for leaf in _leaves(value, f"{dotted}.")} if isinstance(value, dict)
                           else {dotted: path})


def _leaves(table: dict, prefix: str = ""):
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}"


def read_source(path: Path | str, _chain: tuple[Path, ...] = ()) -> ConfigSource:
    """A config file's TOML, on top of the file its top-level ``include`` names
    (relative to it; that file may include another). A ``bus.dbc`` that an
    included file sets is relative to that file. Raises :class:`ConfigError`."""
    path = Path(path)
    raw = read_toml(path)
    include = raw.pop(INCLUDE_KEY, None)
    if include is None:
        return ConfigSource(raw, {key: path for key in _leaves(raw)}, (path,))
    if not isinstance(include, str) or not include:
        raise ConfigError(path, INCLUDE_KEY, f"must be a config file name in quotes, got {include!r}")
    included = (path.parent / include).resolve()
    if not included.exists() and Path(include).name == include and (CONFIG_DIR / include).is_file():
        # a config copied out of config/ alone, that includes one of the package's
        _LOG.warning("%s: [%s] %s is not beside this config: using the package's %s", path, INCLUDE_KEY, include,
                     CONFIG_DIR / include)
        included = CONFIG_DIR / include
    if included in (*_chain, path.resolve()):
        cycle = " -> ".join(map(str, (*_chain, path.resolve(), included)))
        raise ConfigError(path, INCLUDE_KEY, f"include cycle: {cycle}" if _chain else f"{included} is this file itself")
    base = read_source(included, (*_chain, path.resolve()))
    merged, origins = base.raw, dict(base.origins)
    dbc = merged.get("bus", {}).get("dbc") if isinstance(merged.get("bus"), dict) else None
    if isinstance(dbc, str) and dbc:
        merged["bus"]["dbc"] = str((origins["bus.dbc"].parent / dbc).resolve())
    _merge(merged, raw, origins, path)
    return ConfigSource(merged, origins, (path, *base.files))


def load_config(path: Path | str = DEFAULT_CONFIG) -> Config:
    """Read and validate a configuration file (and the one it includes, see
    :func:`read_source`) against :data:`SCHEMA`, then the relations between
    its keys; raises :class:`ConfigError` naming the file that set the key."""
    path = Path(path)
    return _loaded(path, read_source(path))


def _loaded(path: Path, source: ConfigSource) -> Config:
    try:
        return _load(path, source.raw)
    except ConfigError as exc:
        origin = source.origins.get(exc.key, path)
        if origin == path:
            raise
        # A value the included file set: named by that file.
        raise ConfigError(origin, exc.key, f"{exc.reason} (included by {path})") from None


def _load(path: Path, raw: dict[str, Any]) -> Config:
    v = _validated(raw, path)

    def error(key: str, reason: str) -> ConfigError:
        return ConfigError(path, key, reason)

    platforms = []
    for name in PLATFORM_NAMES:
        platform = PlatformConfig(name=name, **v[f"platform.{name}"])
        r, _, units = cable_vectors(platform.home, platform.anchors, platform.attachments)
        closure = closure_margin(wrench_matrix(r, units))
        if not closure.closed:
            raise error(f"platform.{name}.anchors", f"no wrench closure at the home pose (margin {closure.margin:.3g}, "
                        f"smallest singular value {closure.sigma_min:.3g}): the cables cannot hold the platform")
        platforms.append(platform)

    body = BodyConfig(**v["body"])
    if not np.allclose(body.inertia_kg_m2, body.inertia_kg_m2.T) or np.any(np.linalg.eigvalsh(body.inertia_kg_m2) <= 0):
        raise error("body.inertia_kg_m2", "must be symmetric positive definite")

    tension = TensionLimits(**v["tension"])
    if not tension.min_n < tension.max_n:
        raise error("tension.max_n", f"limits out of order: need 0 <= min_n < max_n, got {tension.min_n} and {tension.max_n}")
    if not tension.min_n <= tension.reference_n <= tension.max_n:
        raise error("tension.reference_n", f"must lie within [min_n, max_n] = [{tension.min_n}, {tension.max_n}], "
                                           f"got {tension.reference_n}")

    control = ControlConfig(**v["control"])
    dbc_path = _dbc_path(path, v["bus"]["dbc"])
    bus = v["bus"]
    if bus["data_bitrate"] is None:
        bus["data_bitrate"] = bus["bitrate"]
    elif bus["data_bitrate"] < bus["bitrate"]:
        raise error("bus.data_bitrate", f"must be >= bitrate ({bus['bitrate']} bit/s), got {bus['data_bitrate']}")
    bus["timing"] = _bus_timing(path, bus, v["bus.timing"])
    firmware = FirmwareConfig(**v["firmware"])
    _check_physics_step(path, control.period_s, firmware.physics_dt_s)
    safety = SafetyConfig(**v["safety"])
    if not np.all(safety.safe_box_low < 0) or not np.all(safety.safe_box_high > 0):
        raise error("safety.safe_box_low", "the safe box must contain the home pose (low < 0 < high on every axis)")
    if not np.all(safety.safe_box_low + safety.gait_box_margin < 0) or \
            not np.all(safety.safe_box_high - safety.gait_box_margin > 0):
        raise error("safety.gait_box_margin", "the safe box less the margin must contain the home pose on every axis")
    interference = InterferenceConfig(**v["interference"])
    if interference.eps_r_m < interference.eps_e_m:
        raise error("interference.eps_r_m", f"must be >= eps_e_m ({interference.eps_e_m} m): IETA acts before contact, "
                                            f"got {interference.eps_r_m}")
    trial = TrialConfig(**v["trial"])
    _check_duration(path, trial.duration_s, control.period_s)
    environment = _environment(path, v)
    haptic = _haptic(path, v.get("haptic"), control, interference)

    return Config(
        path=path,
        dbc_path=dbc_path,
        bus=BusConfig(**{k: bus[k] for k in ("bitrate", "fd", "data_bitrate", "load_limit", "timing")}),
        platforms=tuple(platforms),
        body=body,
        tension=tension,
        control=control,
        dkp=DkpConfig(**v["dkp"]),
        estimator=EstimatorConfig(**v["estimator"]),
        impedance=ImpedanceConfig(**v["impedance"]),
        interference=interference,
        safety=safety,
        firmware=firmware,
        gait=GaitParams(**v["walker"]),
        trial=trial,
        environment=environment,
        rig_driver=_rig_driver(path, v["rig"]["driver"]),
        otd=OtdConfig(**v["otd"]),
        haptic=haptic,
    )


def _environment(path: Path, v: dict[str, dict[str, Any]]) -> EnvironmentConfig:
    """``[haptic]``'s virtual environment: sizes and positions as arrays, every size > 0."""
    for key in ("haptic.foot.size_m", "haptic.step.size_m"):
        table, name = key.rsplit(".", 1)
        if np.any(np.asarray(v[table][name]) <= 0):
            raise ConfigError(path, key, f"every size must be > 0 m, got {list(v[table][name])}")

    def law(table: str) -> ContactLaw:
        return ContactLaw(*(v[table][key] for key in ("stiffness_n_m", "damping_n_s_m", "friction")))

    def arrays(table: str, *keys: str) -> dict[str, Any]:
        return {key: np.array(v[table][key], dtype=float) for key in keys}

    return EnvironmentConfig(
        engine=v["haptic"]["environment"] if "haptic" in v else ENVIRONMENT_KEYS["environment"].default,
        timestep_s=v["haptic.mujoco"]["timestep_s"],
        foot=FootConfig(**arrays("haptic.foot", "size_m", "sole_m")),
        floor=FloorConfig(v["haptic.floor"]["height_m"], law("haptic.floor")),
        ball=BallConfig(v["haptic.ball"]["enabled"], v["haptic.ball"]["radius_m"], v["haptic.ball"]["mass_kg"],
                        contact=law("haptic.ball"), **arrays("haptic.ball", "position_m")),
        step=StepConfig(v["haptic.step"]["enabled"], contact=law("haptic.step"), **arrays("haptic.step", "size_m", "position_m")),
    )


def _haptic(path: Path, keys: dict[str, Any] | None, control: ControlConfig,
            interference: InterferenceConfig) -> HapticConfig | None:
    """``[haptic]`` (None when absent), which haptic mode needs; there the IETA
    method cannot be the model's, which predicts from the known gait."""
    if keys is None:
        if control.mode == "haptic":
            raise ConfigError(path, "haptic", 'missing table: [control] mode = "haptic" needs it')
        return None
    if control.mode == "haptic" and interference.ieta_method == "model":
        raise ConfigError(path, "interference.ieta_method", '"model" predicts from the known gait, which [control] '
                                                            'mode = "haptic" has not: use distance, quartic or sextic')
    for key in ("virtual_mass_kg", "virtual_inertia_kg_m2"):
        if not np.all(keys[key] > 0):
            raise ConfigError(path, f"haptic.{key}", f"must be > 0 on every axis, got {keys[key].tolist()}")
    for key in ("translation_damping_n_s_m", "rotation_damping_n_m_s_rad"):
        if not np.all(keys[key] >= 0):
            raise ConfigError(path, f"haptic.{key}", f"must be >= 0 on every axis, got {keys[key].tolist()}")
    return HapticConfig(**{key: value for key, value in keys.items() if key != "environment"})


def _bus_timing(path: Path, bus: dict[str, Any], keys: dict[str, int | None]) -> can.BitTiming | can.BitTimingFd | None:
    """``[bus.timing]`` as python-can's timing (None: the table is absent): every key of
    can.BitTimingFd's on a CAN FD bus, of can.BitTiming's (``nof_samples`` optional) on a
    classic one, giving the ``[bus]`` bit rates exactly: the schedule is judged at those."""
    given = {key: value for key, value in keys.items() if value is not None}
    if not given:
        return None
    fd = bus["fd"]
    wanted = FD_TIMING_KEYS if fd else CLASSIC_TIMING_KEYS
    kind = "CAN FD" if fd else "classic CAN"
    stray = [key for key in given if key not in wanted]
    if stray:
        raise ConfigError(path, f"bus.timing.{stray[0]}", f"not a {kind} timing key ([bus] fd = {str(fd).lower()}): "
                                                          f"[bus.timing] takes {', '.join(wanted)}")
    missing = [key for key in wanted if key not in given and key != "nof_samples"]
    if missing:
        raise ConfigError(path, "bus.timing", f"missing {', '.join(missing)}: a {kind} timing takes {', '.join(wanted)}")
    try:
        timing = (can.BitTimingFd if fd else can.BitTiming)(**given)
    except ValueError as exc:
        raise ConfigError(path, "bus.timing", str(exc)) from None
    rates = [("bitrate", timing.nom_bitrate if fd else timing.bitrate)] + ([("data_bitrate", timing.data_bitrate)] if fd else [])
    for key, rate in rates:
        if rate != bus[key]:
            raise ConfigError(path, "bus.timing", f"gives {rate} bit/s (f_clock / (brp x (1 + tseg1 + tseg2))), "
                                                  f"[bus] {key} is {bus[key]}")
    return timing


def _dbc_path(path: Path, name: str) -> Path:
    """``bus.dbc``, relative to the config file; a bare name of one of the
    package's DBCs that is not beside it (a config copied out of ``config/``
    alone) is the package's, with a warning."""
    dbc = (path.parent / name).resolve()
    if dbc.is_file():
        return dbc
    if dbc.exists():
        raise ConfigError(path, "bus.dbc", f"{dbc} is not a file")
    shipped = CONFIG_DIR / name
    if Path(name).name == name and shipped.is_file():
        _LOG.warning("%s: [bus.dbc] %s is not beside this config: using the package's %s", path, name, shipped)
        return shipped
    raise ConfigError(path, "bus.dbc", f"DBC file {dbc} not found (give its path relative to this config or absolute; "
                                       f"a config changing a few keys can start with include = \"{DEFAULT_CONFIG}\")")


@dataclass(frozen=True)
class ResolvedKey:
    """One key of the configuration as read: its value (as validated, defaults
    filled in; ``bus.dbc`` the DBC's path) and the file that set it (None: the default)."""

    key: str
    value: Any
    origin: Path | None
    note: str = ""  # how the value differs from the one the file gives


def resolved_keys(path: Path | str = DEFAULT_CONFIG) -> tuple[Config, ConfigSource, list[ResolvedKey]]:
    """Every key of :data:`SCHEMA` as the config file ``path`` and the files it
    includes set it, once the whole configuration is valid (raises
    :class:`ConfigError` as :func:`load_config` does); with the config and its source."""
    path = Path(path)
    source = read_source(path)
    config = _loaded(path, source)
    values = _validated(source.raw, path)
    values["bus"].update(dbc=str(config.dbc_path), data_bitrate=config.bus.data_bitrate)  # as _load resolves them
    given = (source.origins["bus.dbc"].parent / source.raw["bus"]["dbc"]).resolve()
    notes = {"bus.dbc": "" if given == config.dbc_path else f"not beside it: the package's {given.name}",
             "bus.data_bitrate": "the bitrate" if "bus.data_bitrate" not in source.origins else ""}
    return config, source, [ResolvedKey(f"{table}.{key}", value, source.origins.get(f"{table}.{key}"),
                                        notes.get(f"{table}.{key}", ""))
                            for table, keys in values.items() for key, value in keys.items()]


def resolved_config(config: Config) -> dict:
    """``config`` as the TOML it loads from again, every key written out (the
    include chain merged, the command line's --rate and --duration and a
    caller's changes applied) and the DBC by its absolute path, so that the copy
    in the run folder loads alone to the very Config that ran; the simulator's
    own table, if the file has one, copied as it stands (unread), so that the
    copy also runs the simulator's walker of the run."""
    sections = {"bus": config.bus, "control": config.control, "tension": config.tension, "body": config.body,
                "dkp": config.dkp, "estimator": config.estimator, "impedance": config.impedance,
                "interference": config.interference, "safety": config.safety, "firmware": config.firmware,
                "walker": config.gait, "trial": config.trial, "otd": config.otd, "haptic": config.haptic,
                **{f"platform.{p.name}": p for p in config.platforms}}
    env = config.environment
    sections.update({"haptic.mujoco": env, "haptic.foot": env.foot, "haptic.floor": _flat(env.floor),
                     "haptic.ball": _flat(env.ball), "haptic.step": _flat(env.step)})
    own = {"bus.dbc": str(config.dbc_path), "rig.driver": config.rig_driver,  # not a section's field
           "haptic.environment": env.engine}
    tables: dict = {}
    for name, keys in SCHEMA.items():
        if name == "bus.timing":  # python-can's timing, its keys those of its kind (classic or FD); absent: none
            if config.bus.timing is not None:
                tables["bus"]["timing"] = dict(config.bus.timing)
            continue
        if sections.get(name, True) is None:  # an optional table the config has not ([haptic])
            continue
        table = tables
        for part in name.split("."):
            table = table.setdefault(part, {})
        for key in keys:
            value = own[f"{name}.{key}"] if f"{name}.{key}" in own else getattr(sections[name], key)
            table[key] = value.tolist() if hasattr(value, "tolist") else value
    simulators = read_source(config.path).raw.get(SIMULATOR_TABLE)
    if simulators is not None:
        tables[SIMULATOR_TABLE] = simulators
    return tables


def _flat(section: Any) -> SimpleNamespace:
    """A section's fields with its contact law's beside them, as its table holds them."""
    fields = {f.name: getattr(section, f.name) for f in dataclasses.fields(section) if f.name != "contact"}
    return SimpleNamespace(**fields, **dataclasses.asdict(section.contact))


def _rig_driver(path: Path, name: str) -> str:
    """``[rig] driver``: the name of an installed rig implementation (the
    ``cdli_hil.rig`` entry points; ``dbc`` when the table is absent)."""
    try:
        entry_point(RIG, name)
    except PluginError as exc:
        raise ConfigError(path, "rig.driver", str(exc)) from None
    return name
