"""Typed configuration: one TOML file with sections vehicle, motor, problem, preview, rules,
driver, training, codegen. Every field has a default (the `default` preset, the paper's
compact car); the `paper` preset switches off what goes beyond arXiv 2402.18076, and `truck4`
and `truck12` are heavy electric trucks with 4 and 12 gears. Loading validates names, types
and ranges and raises EcogearError with one line naming the file and field."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .catalog import BUNDLED
from .errors import EcogearError

# The prefix names C symbols, the A2L's PROJECT and MODULE and the ARXML's packages and
# short names: what all three accept. An AUTOSAR short name (its XSD's IDENTIFIER) is the
# narrowest: a letter, then letters and digits with single underscores between them.
PREFIX_PATTERN = re.compile(r"[A-Za-z](?:_?[A-Za-z0-9])*")
PREFIX_MAX = 64  # with its longest suffix well inside an AUTOSAR short name's 128


def prefix_problem(prefix: str) -> str | None:
    """Why `prefix` cannot name the generated symbols and short names, or None if it can."""
    if not PREFIX_PATTERN.fullmatch(prefix):
        return (f"{prefix!r} is not a C identifier, A2L name and AUTOSAR short name (a letter, "
                "then letters, digits and single underscores, not at the end)")
    if len(prefix) > PREFIX_MAX:
        return f"{prefix!r}: at most {PREFIX_MAX} characters"
    return None


def _pos(**kw: Any) -> Any:
    """A field that must be > 0."""
    return field(metadata={"check": "positive"}, **kw)


def _nonneg(**kw: Any) -> Any:
    return field(metadata={"check": "nonnegative"}, **kw)


def _unit(**kw: Any) -> Any:
    """A field in (0, 1]."""
    return field(metadata={"check": "unit"}, **kw)


@dataclass(frozen=True)
class VehicleConfig:
    # Paper Table 1.
    mass_kg: float = _pos(default=1533.0)
    rolling_resistance: float = _nonneg(default=0.01)
    transmission_efficiency: float = _unit(default=0.96)
    gear_ratios: tuple[float, ...] = _pos(default=(3.4, 1.5))
    final_drive: float = _pos(default=3.94)
    aero_coeff_kg_per_m: float = _nonneg(default=0.45864)  # A_v = rho*Cd*Af/2
    # Not in the paper (see README, "Model parameters"): a compact-car rotating-mass factor
    # and a 205/55 R16 tyre's dynamic rolling radius.
    rotating_mass_factor: float = _pos(default=1.05)
    wheel_radius_m: float = _pos(default=0.30)
    gravity_mps2: float = _pos(default=9.81)


@dataclass(frozen=True)
class MotorConfig:
    """An 80 kW / 200 N*m / 12,000 rpm PMSM, the class of the Nissan Leaf (2010) and BMW i3
    machines. The default efficiency map is generated from the loss model below."""

    peak_torque_nm: float = _pos(default=200.0)
    peak_power_w: float = _pos(default=80_000.0)
    max_speed_rpm: float = _pos(default=12_000.0)
    # Loss model P_loss = k_cu T^2 + k_h w + k_e w^2 + k_w w^3 + P_0 + k_fw (w/w_b - 1)_+^2,
    # w in rad/s, w_b the base speed peak_power/peak_torque.
    copper_w_per_nm2: float = _nonneg(default=0.12)
    hysteresis_w_s_per_rad: float = _nonneg(default=0.35)
    eddy_w_s2_per_rad2: float = _nonneg(default=4.0e-4)
    windage_w_s3_per_rad3: float = _nonneg(default=1.0e-7)
    constant_w: float = _nonneg(default=150.0)
    field_weakening_w: float = _nonneg(default=800.0)
    # A user map (CSV: torque_nm, speed_rpm and efficiency or power_w) replaces the loss model
    # as the "test data" the power polynomial is fitted to. Like every path in a config
    # (training cycles, preview.recorded_dir), relative to the config file.
    map_csv: str = ""
    # A user map must cover the envelope (speeds, motoring and generating torque), else it
    # is refused; true accepts an incomplete one (the polynomial then extrapolates).
    allow_extrapolation: bool = False


# The loss model the default map is generated from; a user map (map_csv) replaces it.
LOSS_MODEL_FIELDS = ("copper_w_per_nm2", "hysteresis_w_s_per_rad", "eddy_w_s2_per_rad2",
                     "windage_w_s3_per_rad3", "constant_w", "field_weakening_w")


@dataclass(frozen=True)
class ProblemConfig:
    horizon: int = _pos(default=8)
    dt_s: float = _pos(default=1.0)
    # Energy-equivalent cost of one gear change. 1.5 kJ (0.42 Wh) is about the kinetic
    # energy lost in a 0.3 s torque interruption at 50 km/h plus synchroniser wear; it stops
    # the MPC from trading a shift for a few joules (gear hunting) without blocking real gains.
    shift_cost_j: float = _nonneg(default=1500.0)
    # After a shift the gear is held for at least this long (0 = off).
    min_dwell_s: float = _nonneg(default=0.0)
    # Which MPC: "gearshift" (the paper's: the gear over a given speed trace, in time steps)
    # or "ecodrive" (speed within a band and gear together along distance, [ecodrive]).
    kind: str = "gearshift"


PROBLEM_KINDS = ("gearshift", "ecodrive")


@dataclass(frozen=True)
class EcoDriveConfig:
    """The eco-drive MPC (predictive cruise with predictive shifting, ecogear.ecodrive): the
    speed may move within a band around the set speed and the gear is chosen with it, from
    the slope and speed limits of the road ahead (an ADASIS-like horizon), along distance.
    VECTO's PCC defaults: 8 km/h under and 5 km/h over the set speed, never below 50 km/h,
    1,500 m of preview."""

    step_m: float = _pos(default=50.0)
    horizon_m: float = _pos(default=1500.0)
    set_speed_kmh: float = _pos(default=80.0)
    under_kmh: float = _nonneg(default=8.0)
    over_kmh: float = _nonneg(default=5.0)
    min_speed_kmh: float = _pos(default=50.0)
    # The exact DP's speed grid, and how far below the band it reaches (a climb beyond the
    # vehicle's power drags the speed below the band; going there by choice costs the band
    # penalty per m/s under the band and step).
    grid_kmh: float = _pos(default=0.25)  # halving it moves the energy by < 0.05 % (README)
    grid_slack_kmh: float = _nonneg(default=12.0)
    band_penalty_j_per_mps: float = _nonneg(default=1.0e6)
    # Weight of trip time in the cost (W: joules per second); 0 derives it: the weight at
    # which steady cruising at the set speed on a flat road is optimal (ecodrive.physics).
    # Evaluation finds it per route so that the trip time equals cruise control's; training
    # draws it from this span of factors on that derived weight (at each window's set speed).
    time_weight_w: float = _nonneg(default=0.0)
    time_weight_span: tuple[float, ...] = _pos(default=(0.6, 1.6))
    # The kinetic energy at the end of a window is worth this many joules per joule (the
    # MPC's terminal value; a mission books its end's kinetic energy at face value).
    terminal_ke_weight: float = _nonneg(default=1.2)
    # The network's training data: this many synthetic hilly roads of this length (and this
    # many more to select its snapshot on, with the training routes), that many windows per
    # point of each road to start with, then rounds that add the states its own closed loop
    # drives into (ecogear.ecodrive.train).
    epochs: int = _pos(default=50)
    batch_size: int = _pos(default=256)  # 1024 (the gear-only default) trained a third as well
    synthetic_routes: int = _pos(default=16)
    synthetic_length_m: float = _pos(default=30_000.0)
    validation_routes: int = _nonneg(default=3)
    windows_per_point: int = _pos(default=4)
    rounds: int = _pos(default=4)
    # The window epochs' gears also learn by cross-entropy (this weight on its mean over a
    # window's steps) towards the window's best gears at the plan's own speeds
    # (ecogear.ecodrive.loss.best_gears): the relaxed cost's gradient vanishes once the
    # softmax saturates on one gear. 0: the relaxed cost alone (truck12 then holds gear 9
    # where the DP drives 10-12; its gaps at 0 / 30 / 100 over three seeds are in
    # docs/ecodrive.md).
    gear_target_weight: float = _nonneg(default=100.0)
    # Then closed-loop sequence training (ecogear.ecodrive.rollout): this many epochs of
    # rollouts of rollout_steps consecutive decisions from the network's own closed-loop
    # states, in `rounds` rounds (0: none), rollout_batch of them a step. 1024 at 2e-3 is
    # 2.3x faster than 256 at 1e-3 and scored alike (seed 0: 0.62 against 0.57 % for truck4,
    # 2.20 against 2.14 % for truck12; docs/ecodrive.md).
    rollout_epochs: int = _nonneg(default=60)
    rollout_steps: int = _pos(default=20)
    rollout_batch: int = _pos(default=1024)
    rollout_learning_rate: float = _pos(default=2e-3)
    # rollout starts whose window reaches a town or a stop (the handover to the driver model
    # within the horizon) are taken this many more times: they are a sixth of the starts,
    # and the approach to them was what the networks lost on `regional` (2026-12-24, seeds 0
    # and 2: truck4 0.387 / 0.373 -> 0.341 / 0.236 % above the receding DP; docs/ecodrive.md)
    rollout_approach_repeat: int = _nonneg(default=3)
    # the gears' cross-entropy (as gear_target_weight) on the rollouts' terminal plan too;
    # off by default (truck4 has not been measured with it), truck12's preset sets 100
    rollout_gear_target_weight: float = _nonneg(default=0.0)
    # the rollouts' snapshot is also scored (closed loop on the validation roads, as at each
    # round's end) every this many rollout epochs within a round (0: at round ends only)
    rollout_score_every: int = _nonneg(default=3)
    # the rollouts' snapshots scored and kept are an exponential moving average of the
    # weights with this decay a step (0: the weights as they are; below 1). Off by default
    # (truck4 has not been measured with it); truck12's preset sets 0.97, about two epochs
    # of its 14 steps an epoch
    rollout_ema_decay: float = _nonneg(default=0.0)
    # each driven rollout step's gear: this weight on its cross-entropy towards the best
    # gears of the speeds driven (ecogear.ecodrive.rollout); 0: none, truck12's preset 100
    rollout_step_gear_weight: float = _nonneg(default=0.0)
    # each rollout start its own time weight, drawn as the closed loops' are (log-uniform
    # over time_weight_span), instead of the one its road's closed loop drove at that round
    # (a road's starts all at one weight: a round's rollouts saw ~20 weights). Off by
    # default (truck4 has not been measured with it); truck12's preset sets it
    rollout_start_time_weights: bool = False
    # How the plans' later end speeds are read in training (the first step reads the same
    # either way, and it is all the closed loop and the C read): a raw output of 0 holds the
    # plan's previous end speed (True) or the speed now (False, before 2026-12-24 evening).
    # Held against the previous one, lowering one step's output lowers the rest of the plan
    # with it: the early, gradual coasting down to a falling limit that the DP's plans make
    # is one move of the optimiser instead of a ramp over a dozen outputs. Over seeds 0-9
    # truck12's `regional` 0.50 (0.68) -> 0.35 (0.46) % median (worst) above the receding
    # DP; truck4's seeds 0-2 lower on every route (`regional` 0.24 (0.25) -> 0.14 (0.18))
    plan_hold_previous: bool = True
    # torch.compile the relaxed cost (4x faster per batch after a minute of compiling) and
    # the rollouts' step and terminal plan (2.3x faster per batch)
    compile_loss: bool = True
    # The routes the network trains on (besides its synthetic hills) and is evaluated on
    # (epa65-return, longhaul-hills and longhaul-traffic it never sees).
    training_routes: tuple[str, ...] = ("epa65", "regional")
    routes: tuple[str, ...] = ("epa65", "regional", "epa65-return", "longhaul-hills",
                               "longhaul-traffic")


@dataclass(frozen=True)
class DriverConfig:
    """The driver model that turns a route (along distance) into the time trace every
    controller sees (ecogear.route); time-based cycles do not use it."""

    accel_mps2: float = _pos(default=1.0)  # comfort acceleration towards a higher target
    decel_mps2: float = _pos(default=1.0)  # comfort braking for lower targets and stops
    speed_limit_kmh: float = _nonneg(default=0.0)  # a speed limiter; 0: the top speed


PREVIEW_MODELS = ("perfect", "hold", "const-accel", "decay", "planner", "recorded")


@dataclass(frozen=True)
class PreviewConfig:
    """What the controller is told about the next N steps (see ecogear.preview)."""

    model: str = "perfect"
    # decay: the last step's acceleration is multiplied by this per second of look-ahead.
    decay_per_s: float = _unit(default=0.6)
    # planner: standard deviation of the speed error at the end of the horizon (grows
    # linearly with look-ahead), its correlation time along the route, and the seed.
    planner_error_mps: float = _nonneg(default=2.0)
    planner_correlation_s: float = _pos(default=10.0)
    planner_seed: int = 0
    # recorded: a folder with one CSV of logged predictions per cycle, CYCLE.csv.
    recorded_dir: str = ""


@dataclass(frozen=True)
class RulesConfig:
    """Shift schedule in motor-speed fractions of the speed limit, so it works for any gear
    count: upshift when the motor would spin faster than (upshift + demand_gain*demand)*limit,
    downshift when the lower gear would spin slower than that minus hysteresis."""

    upshift_fraction: float = _unit(default=0.35)
    demand_gain: float = _nonneg(default=0.30)
    hysteresis_fraction: float = _nonneg(default=0.10)


@dataclass(frozen=True)
class TrainingConfig:
    cycles: tuple[str, ...] = ("nedc", "wltc3b", "udds")
    validation_cycle: str = "nedc"
    hidden: tuple[int, ...] = _pos(default=(64, 64))
    softargmax_k: float = _pos(default=10.0)
    epochs: int = _pos(default=300)
    learning_rate: float = _pos(default=1e-3)
    batch_size: int = _pos(default=1024)
    seed: int = 0
    w_cost: float = _pos(default=1.0)
    # Weight of the B(1-B) penalty; 0.2 measured best of {0, 0.05, 0.2} on the default preset.
    w_binary: float = _nonneg(default=0.2)
    use_grade: bool = False
    augment: bool = True
    # Anti-chatter: the current gear's logit gets this bonus before the argmax (hysteresis
    # in logit units). With tune_shift_margin it is grid-searched in closed loop on the
    # training cycles after training, and shift_margin is ignored.
    tune_shift_margin: bool = True
    # Every this many epochs from a third of the way on, the net is scored in closed loop on
    # the training cycles and the best snapshot is the one kept (0: keep the last).
    select_every: int = _nonneg(default=10)
    # planner preview: train on this many error realisations of each cycle (none of them
    # the one evaluation uses); other previews are deterministic and use one.
    preview_realisations: int = _pos(default=3)
    # Train this many networks, from seeds seed, seed + 1000, ..., and keep the one that
    # drives the training cycles best in closed loop (its mean gap with its tuned shift
    # margin): one draw can land 0.2 points worse on one cycle than another (issue 27).
    # The gear-only trainer's, as epochs is: the eco-drive trainer has its own (ecodrive.*).
    restarts: int = _pos(default=1)
    # Closed-loop sequence training after the window epochs (nn/rollout.py): this many
    # epochs of rollouts of rollout_steps consecutive decisions.
    rollout_epochs: int = _nonneg(default=0)
    rollout_steps: int = _pos(default=16)
    rollout_batch: int = _pos(default=256)
    rollout_learning_rate: float = _pos(default=1e-4)
    shift_margin: float = _nonneg(default=0.0)
    # The loss's per-step cost scale and cap (J): 0 derives them from the vehicle and the
    # problem (nn/train.py: cost_scales), and the manifest records what was used.
    cost_scale_j: float = _nonneg(default=0.0)
    cost_cap_j: float = _nonneg(default=0.0)
    # Continuation: the loss's shift cost grows linearly from 0 to its value over this
    # fraction of the window epochs (0: the full cost from the start).
    shift_ramp: float = _nonneg(default=0.0)
    # Continuation in the soft-argmax: K grows linearly from K/10 to softargmax_k over this
    # fraction of the window epochs (0: K from the start), so the softmax does not saturate
    # on a wrong gear before the costs have been learned.
    k_ramp: float = _nonneg(default=0.0)
    # Annealing against early saturation: the binary penalty's weight starts at
    # -binary_start (rewarding spread-out B, which keeps the softmax's gradient alive) and
    # grows linearly to w_binary over binary_ramp of the window epochs (0: w_binary at once).
    binary_ramp: float = _nonneg(default=0.0)
    binary_start: float = _nonneg(default=0.0)
    # The window loss's gears also learn by cross-entropy (this weight on its mean over the
    # steps) towards each window's optimal gears under the same training costs (a Viterbi
    # pass over them: the window's exact MPC, computed once). 0: the paper's relaxed cost
    # alone; truck12's preset sets 3 (its ARB transient, docs/training.md).
    gear_target_weight: float = _nonneg(default=0.0)


@dataclass(frozen=True)
class CodegenConfig:
    prefix: str = "ecogear"
    max_accel_mps2: float = _pos(default=10.0)
    # The cycles and routes the self-test's golden windows and the benchmark's windows come
    # from (ecogear-bench --windows overrides the benchmark's).
    windows: tuple[str, ...] = ("nedc", "wltc3b", "udds")


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    motor: MotorConfig = field(default_factory=MotorConfig)
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    preview: PreviewConfig = field(default_factory=PreviewConfig)
    rules: RulesConfig = field(default_factory=RulesConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    ecodrive: EcoDriveConfig = field(default_factory=EcoDriveConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    codegen: CodegenConfig = field(default_factory=CodegenConfig)
    # Directory that relative paths (motor.map_csv) are resolved against.
    base_dir: str = field(default=".", compare=False)

    def cycle_path(self, name: str) -> str:
        """A cycle named in the config: a bundled name as it is, a CSV path relative to the
        config file (as every path in a config is)."""
        return name if name in BUNDLED else str(Path(self.base_dir) / name)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("base_dir")
        return d

    def _hashed(self) -> dict[str, Any]:
        """to_dict() without what cannot matter: for the gear-only problem the eco-drive
        section and the problem's kind (so its digests are those from before eco-drive
        existed); a user map's loss-model fields, which the map replaces."""
        d = self.to_dict()
        if self.problem.kind == "gearshift":
            d.pop("ecodrive")
            d["problem"].pop("kind")
        if self.motor.map_csv:
            for name in LOSS_MODEL_FIELDS:
                d["motor"].pop(name)
        return d

    def physics_digest(self) -> str:
        """SHA-256 of what a generated DP routine's decisions depend on: the vehicle, the
        motor (a user map by its contents, not its name), the problem, the preview and the
        input guard; not the symbol prefix, the training or the window cycles. What
        PREFIX_model_hash returns for a DP routine ("dp:" and this), so a library is checked
        against a config without the code generator."""
        d = self._hashed()
        if self.motor.map_csv:
            d["motor"]["map_csv"] = hashlib.sha256(
                (Path(self.base_dir) / self.motor.map_csv).read_bytes()).hexdigest()
        keep = {k: d[k] for k in ("vehicle", "motor", "problem", "preview")}
        if "ecodrive" in d:
            keep["ecodrive"] = d["ecodrive"]
        keep["max_accel_mps2"] = self.codegen.max_accel_mps2
        return hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of every field that matters (base_dir excluded; the
        loss-model fields too when a user map replaces the loss model)."""
        blob = json.dumps(self._hashed(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()


def per_unit_losses(peak_torque_nm: float, peak_power_w: float) -> dict[str, float]:
    """The default machine's loss model (MotorConfig) scaled to another rating: every term is
    the same fraction of the rated power at the same per-unit torque T/T_peak and per-unit
    speed w/w_b (w_b = P_peak/T_peak), as for a geometrically similar machine at the same
    current and flux densities. README ("Truck presets") checks the result against FASTSim's
    large-motor efficiency curve."""
    ref = MotorConfig()
    p = peak_power_w / ref.peak_power_w
    t = peak_torque_nm / ref.peak_torque_nm
    wb = (peak_power_w / peak_torque_nm) / (ref.peak_power_w / ref.peak_torque_nm)
    return {"copper_w_per_nm2": ref.copper_w_per_nm2 * p / t**2,
            "hysteresis_w_s_per_rad": ref.hysteresis_w_s_per_rad * p / wb,
            "eddy_w_s2_per_rad2": ref.eddy_w_s2_per_rad2 * p / wb**2,
            "windage_w_s3_per_rad3": ref.windage_w_s3_per_rad3 * p / wb**3,
            "constant_w": ref.constant_w * p,
            "field_weakening_w": ref.field_weakening_w * p}


# The heavy trucks' common ground (README, "Truck presets", gives each value's source): a
# 40 t tractor-semitrailer on truck tyres, its drag area, and the truck cycles and routes.
_TRUCK_VEHICLE = {"mass_kg": 40_000.0, "rolling_resistance": 0.005,
                  "aero_coeff_kg_per_m": 0.5 * 1.2 * 0.546 * 10.4, "rotating_mass_factor": 1.03,
                  "wheel_radius_m": 0.49}
# Trained with the grade window (a constant-speed cruise differs only in its grade) and
# annealed (binary_*, k_ramp: the 12-gear softmax otherwise saturates on a wrong gear
# early); README ("Truck presets") has the figures behind each choice.
_TRUCK_TRAINING = {"cycles": ["arb-transient", "epa55", "epa65", "regional"],
                   "validation_cycle": "epa65", "use_grade": True, "binary_ramp": 0.6,
                   "binary_start": 4.0, "k_ramp": 0.3}
TRUCK_ROUTES = ("longhaul-hills", "longhaul-traffic")  # evaluated, never trained on

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # Three networks, the best kept (training.restarts; docs/training.md has the figures).
    "default": {"training": {"restarts": 3}},
    # As in the paper: no shift cost, no dwell, trained on NEDC only.
    "paper": {
        "problem": {"shift_cost_j": 0.0, "min_dwell_s": 0.0},
        # the loss's scale and cap pinned where they were before they were derived from the
        # shift cost (0 here: derived, 200 J and 1 kJ), so the paper's figure stays trained
        # as it was
        "training": {"cycles": ["nedc"], "validation_cycle": "nedc", "augment": False,
                     "w_binary": 0.05, "cost_scale_j": 1000.0, "cost_cap_j": 5000.0},
    },
    # Mercedes-Benz eActros 600 class: two motors on an e-axle with a 4-speed gearbox,
    # 600 kW peak.
    "truck4": {
        "vehicle": {**_TRUCK_VEHICLE, "transmission_efficiency": 0.97,
                    "gear_ratios": [2.13, 1.65, 1.285, 1.0], "final_drive": 16.5},
        "motor": {"peak_torque_nm": 1400.0, "peak_power_w": 600_000.0,
                  "max_speed_rpm": 10_000.0, **per_unit_losses(1400.0, 600_000.0)},
        "problem": {"shift_cost_j": 15_000.0},
        "driver": {"speed_limit_kmh": 105.0},
        "training": {**_TRUCK_TRAINING, "epochs": 150},
        "codegen": {"windows": _TRUCK_TRAINING["cycles"]},
    },
    # Volvo FH Electric class: three motors, 490 kW, behind a 12-speed I-Shift AMT.
    "truck12": {
        "vehicle": {**_TRUCK_VEHICLE, "transmission_efficiency": 0.96,
                    "gear_ratios": [14.94, 11.73, 9.04, 7.09, 5.54, 4.35, 3.44, 2.70, 2.08,
                                    1.63, 1.27, 1.00], "final_drive": 3.08},
        "motor": {"peak_torque_nm": 1875.0, "peak_power_w": 490_000.0,
                  "max_speed_rpm": 6_000.0, **per_unit_losses(1875.0, 490_000.0)},
        "problem": {"shift_cost_j": 15_000.0},
        "driver": {"speed_limit_kmh": 105.0},
        # 12x the windows of one gear; the gears' cross-entropy towards each window's exact
        # MPC: over seeds 0-4 the ARB transient's worst seed 1.09 -> 0.23 % above dp
        "training": {**_TRUCK_TRAINING, "epochs": 50, "gear_target_weight": 3.0},
        "codegen": {"windows": _TRUCK_TRAINING["cycles"]},
        # the gears' cross-entropy in the rollouts too: over seeds 0-2 `regional`'s worst
        # seed 0.63 -> 0.20 % above the receding DP; each driven step's gear towards the
        # best gears of the speeds driven, and the weights' moving average scored: over
        # seeds 0-4 `regional` median 0.70 -> 0.58 %, `epa65` 0.39 -> 0.30 %; each rollout
        # start at its own time weight: `regional` 0.58 (0.67) -> 0.51 (0.55) % over seeds
        # 0-4; rollouts of 30 steps (the horizon) instead of 20: `regional` -> 0.44 (0.51),
        # `epa65` 0.29 (0.35) -> 0.26 (0.27) % (docs/ecodrive.md); with the plans held
        # against their previous speed, rollouts of 40 steps for 45 epochs (the same steps a
        # training): over seeds 0-9 `epa65` 0.20 (0.32) -> 0.19 (0.26), the unseen routes'
        # worst 0.31 -> 0.24, `regional` 0.35 (0.46) -> 0.33 (0.43) %
        "ecodrive": {"rollout_gear_target_weight": 100.0, "rollout_step_gear_weight": 100.0,
                     "rollout_ema_decay": 0.97, "rollout_start_time_weights": True,
                     "rollout_steps": 40, "rollout_epochs": 45},
    },
}

MAX_GEARS = 16  # the C routines' allowed-gear masks are 32 bits; 16 keeps the tables small

_SECTIONS = {f.name: f.type for f in dataclasses.fields(Config) if f.name != "base_dir"}


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is tuple:
        return f"list of {_type_name(typing.get_args(tp)[0])}"
    return {float: "number", int: "integer", bool: "boolean", str: "string"}.get(tp, str(tp))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is tuple:
        if not isinstance(value, list | tuple) or not value:
            raise EcogearError(f"{where}: expected a non-empty {_type_name(tp)}, got {value!r}")
        inner = typing.get_args(tp)[0]
        return tuple(_coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value))
    ok = {
        float: isinstance(value, int | float) and not isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        bool: isinstance(value, bool),
        str: isinstance(value, str),
    }[tp]
    if not ok:
        name = _type_name(tp)
        article = "an" if name[0] in "aeiou" else "a"
        raise EcogearError(f"{where}: expected {article} {name}, got {value!r}")
    if tp is float:
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise EcogearError(f"{where}: must be finite, got {value!r}")
    return value


def _check_range(value: Any, check: str | None, where: str) -> None:
    if isinstance(value, tuple):
        for i, v in enumerate(value):
            _check_range(v, check, f"{where}[{i}]")
        return
    if check == "positive" and not value > 0:
        raise EcogearError(f"{where}: must be > 0, got {value!r}")
    if check == "nonnegative" and not value >= 0:
        raise EcogearError(f"{where}: must be >= 0, got {value!r}")
    if check == "unit" and not 0 < value <= 1:
        raise EcogearError(f"{where}: must be in (0, 1], got {value!r}")


def _build_section(cls: type, raw: dict[str, Any], src: str, name: str, base: Any) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    updates: dict[str, Any] = {}
    for key, value in raw.items():
        where = f"{src}: {name}.{key}"
        if key not in fields:
            raise EcogearError(f"{where}: unknown key (known: {', '.join(fields)})")
        tp = hints[key]
        if isinstance(tp, types.UnionType):  # pragma: no cover - no optional fields today
            tp = typing.get_args(tp)[0]
        v = _coerce(value, tp, where)
        _check_range(v, fields[key].metadata.get("check"), where)
        updates[key] = v
    return dataclasses.replace(base, **updates)


def _apply(cfg: Config, raw: dict[str, Any], src: str) -> Config:
    sections: dict[str, Any] = {}
    for name, body in raw.items():
        if name not in _SECTIONS:
            raise EcogearError(f"{src}: unknown section [{name}] (known: {', '.join(_SECTIONS)})")
        if not isinstance(body, dict):
            raise EcogearError(f"{src}: [{name}] must be a table, got {body!r}")
        cls = typing.get_type_hints(Config)[name]
        sections[name] = _build_section(cls, body, src, name, getattr(cfg, name))
    return dataclasses.replace(cfg, **sections)


def _validate(cfg: Config, src: str, check_files: bool = True) -> None:
    if cfg.problem.horizon > 64:
        raise EcogearError(f"{src}: problem.horizon: at most 64 steps, got {cfg.problem.horizon}")
    if len(cfg.vehicle.gear_ratios) > MAX_GEARS:
        raise EcogearError(f"{src}: vehicle.gear_ratios: at most {MAX_GEARS} gears")
    if list(cfg.vehicle.gear_ratios) != sorted(cfg.vehicle.gear_ratios, reverse=True):
        raise EcogearError(
            f"{src}: vehicle.gear_ratios: must be in descending order (1st gear first), "
            f"got {list(cfg.vehicle.gear_ratios)}"
        )
    if cfg.problem.kind not in PROBLEM_KINDS:
        raise EcogearError(f"{src}: problem.kind: unknown problem {cfg.problem.kind!r} "
                           f"(known: {', '.join(PROBLEM_KINDS)})")
    if cfg.problem.kind == "ecodrive":
        _validate_ecodrive(cfg, src)
    if (why := prefix_problem(cfg.codegen.prefix)) is not None:
        raise EcogearError(f"{src}: codegen.prefix: {why}")
    if cfg.preview.model not in PREVIEW_MODELS:
        raise EcogearError(f"{src}: preview.model: unknown model {cfg.preview.model!r} "
                           f"(known: {', '.join(PREVIEW_MODELS)})")
    if cfg.preview.model == "recorded" and not cfg.preview.recorded_dir:
        raise EcogearError(f"{src}: preview.recorded_dir: needed for preview.model = "
                           "'recorded' (a folder of CYCLE.csv prediction logs)")
    if cfg.training.validation_cycle == "":
        raise EcogearError(f"{src}: training.validation_cycle: must name a cycle")
    if check_files:
        named = [(f"training.cycles[{i}]", c) for i, c in enumerate(cfg.training.cycles)]
        named.append(("training.validation_cycle", cfg.training.validation_cycle))
        named += [(f"codegen.windows[{i}]", c) for i, c in enumerate(cfg.codegen.windows)]
        for key, name in named:
            if name not in BUNDLED and not Path(cfg.cycle_path(name)).is_file():
                raise EcogearError(f"{src}: {key}: {name!r} is neither a bundled cycle "
                                   f"({', '.join(BUNDLED)}) nor a CSV file (relative to the "
                                   "config file)")


def _validate_ecodrive(cfg: Config, src: str) -> None:
    e = cfg.ecodrive
    if cfg.problem.min_dwell_s > 0:  # refused, not ignored: no part of it would honour it
        raise EcogearError(f"{src}: problem.min_dwell_s: the eco-drive problem has no minimum "
                           f"dwell yet (its DP, network and routine would ignore "
                           f"{cfg.problem.min_dwell_s:g} s); set it to 0 and limit shifts "
                           "with problem.shift_cost_j")
    steps = e.horizon_m / e.step_m
    if abs(steps - round(steps)) > 1e-9 or not 2 <= round(steps) <= 64:
        raise EcogearError(f"{src}: ecodrive.horizon_m: must be 2 to 64 whole steps of "
                           f"ecodrive.step_m = {e.step_m:g} m, got {e.horizon_m:g} m")
    if e.min_speed_kmh >= e.set_speed_kmh:
        raise EcogearError(f"{src}: ecodrive.min_speed_kmh: must be below set_speed_kmh "
                           f"({e.set_speed_kmh:g}), got {e.min_speed_kmh:g}")
    lo_hi = e.time_weight_span
    if len(lo_hi) != 2 or not 0 < lo_hi[0] < lo_hi[1]:
        raise EcogearError(f"{src}: ecodrive.time_weight_span: expected [low, high] with "
                           f"0 < low < high, got {list(lo_hi)}")
    if not e.rollout_ema_decay < 1.0:
        raise EcogearError(f"{src}: ecodrive.rollout_ema_decay: must be below 1 (0: no "
                           f"average), got {e.rollout_ema_decay:g}")


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """A TOML file's table; a missing, unreadable or malformed file is one line naming it."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EcogearError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise EcogearError(f"{path}: is a directory, expected a TOML file") from None
    except UnicodeDecodeError:
        raise EcogearError(f"{path}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as e:
        raise EcogearError(f"{path}: invalid TOML: {e}") from None


def with_overrides(cfg: Config, raw: dict[str, Any], src: str) -> Config:
    """cfg with a TOML-shaped table of overrides applied ({"vehicle": {"mass_kg": 18000}}),
    validated as a config file is; errors name `src`."""
    cfg = _apply(cfg, raw, src)
    _validate(cfg, src)
    return cfg


def load_config(path: str | Path | None = None, preset: str = "default") -> Config:
    """The preset's config, overridden by the TOML file at `path` if given."""
    if preset not in PRESETS:
        raise EcogearError(f"--preset: unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    cfg = _apply(Config(), PRESETS[preset], f"preset {preset}")
    src = f"preset {preset}"
    if path is not None:
        p = Path(path)
        src = str(p)
        cfg = _apply(cfg, read_toml(p, "config file"), src)
        cfg = dataclasses.replace(cfg, base_dir=str(p.resolve().parent))
    _validate(cfg, src)
    return cfg


def config_from_dict(raw: dict[str, Any], where: str, base_dir: str | Path = ".") -> Config:
    """A Config from Config.to_dict() output (e.g. a manifest), validated like a file except
    that the training cycles it names need not exist any more; motor.map_csv is resolved
    against base_dir."""
    cfg = _apply(Config(), raw, where)
    cfg = dataclasses.replace(cfg, base_dir=str(Path(base_dir).resolve()))
    _validate(cfg, where, check_files=False)
    return cfg
