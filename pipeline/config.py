"""The typed configuration schema, loading, overrides and validation.

Every key the pipeline reads lives in one dataclass below, with its default, its allowed range and
a comment saying where the value comes from (the paper, its predecessors, or our own choice and why).
`pipeline/conf/<name>.yaml` files only override defaults; dotted `key=value` overrides come last.

`load_config(name, overrides)` returns a validated `Config` or raises `ConfigError`, whose message
is one line naming the key and what is allowed. Nothing in this module does any work beyond that.
"""

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

CONF_DIR = Path(__file__).resolve().parent / "conf"


class ConfigError(ValueError):
    """A bad configuration: the message is one line a person can act on."""


def spec(default: Any, *, ge: float | None = None, gt: float | None = None,
         le: float | None = None, lt: float | None = None, choices: tuple | None = None):
    """A dataclass field with its allowed range kept in the field's metadata."""
    meta = {k: v for k, v in dict(ge=ge, gt=gt, le=le, lt=lt, choices=choices).items()
            if v is not None}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------------------------------
# maps: the seeded evaluation environments
# --------------------------------------------------------------------------------------------------
@dataclass
class MapsConfig:
    # Number of evaluation environments; the paper evaluates on 20.
    count: int = spec(20, ge=1, le=10_000)
    # Map k is generated from SeedSequence([base_seed, k]) alone, so it does not depend on `count`.
    base_seed: int = spec(20240, ge=0)
    # Side of the square mission area, m (paper: 80 m x 80 m).
    size: float = spec(80.0, ge=1.0, le=10_000.0)
    # Landmarks per map (paper: 20). Each is a point feature and a round obstacle.
    landmarks: int = spec(20, ge=0, le=100_000)
    # Obstacle radius of a landmark, m. Our choice: a pillar-sized 0.5 m keeps the APF planner's
    # repulsion local while still forcing detours.
    landmark_radius: float = spec(0.5, ge=0.01, le=100.0)
    # Minimum distance between landmark centres, m. Our choice: 5 m leaves >= 4 m of free gap
    # between obstacles, wide enough for the APF planner to pass between two of them.
    min_spacing: float = spec(5.0, ge=0.05, le=1_000.0)
    # Width of the band along the walls that holds no landmark, no robot start and (later) no
    # frontier, m. Our choice: 4 m, two 2 m virtual-map cells (the paper forbids boundary cells).
    boundary_band: float = spec(4.0, ge=0.0)
    # Starting positions stored per map. Paper/predecessor team: 3 robots. The paper config stores 5
    # so the team-size sweep (2-5) uses a prefix of the same starts.
    robots: int = spec(3, ge=1, le=8)
    # Largest distance between any two starting robots, m: the sonar range (7.5 m) so that every
    # pair observes each other for SLAM initialisation, as the paper requires.
    start_max_distance: float = spec(7.5, gt=0.0, le=1_000.0)
    # Smallest distance between two starting robots, m (our choice: room to turn without colliding).
    start_min_distance: float = spec(2.0, ge=0.0, le=1_000.0)
    # Free space kept between a robot's start and any landmark surface, m (our choice).
    start_clearance: float = spec(1.5, ge=0.0, le=1_000.0)
    # Rejection-sampling attempts before generation gives up with a clear error.
    max_tries: int = spec(20_000, ge=1, le=10_000_000)


# --------------------------------------------------------------------------------------------------
# sim: the simulator, its sensors, SLAM, local planner and communication
# --------------------------------------------------------------------------------------------------
@dataclass
class MotionConfig:
    # Paper: constant speed 1 m/s, one step per second, moving only along the heading.
    step_length: float = spec(1.0, gt=0.0)
    # Paper: the robot rotates by at most 15 degrees per step.
    max_turn_deg: float = spec(15.0, gt=0.0, le=180.0)


@dataclass
class OdometryConfig:
    # Paper: accelerometer (translation) error 0.05 m per step, a 95 % maximum error.
    accel_bound: float = spec(0.05, gt=0.0, le=1.0)
    # Authors' simulator: the accelerometer bound is min(accel_bound, 5 % of the step's length).
    accel_fraction: float = spec(0.05, gt=0.0, le=1.0)
    # Paper: gyro error 0.5 degrees per step, a 95 % maximum error.
    gyro_bound_deg: float = spec(0.5, gt=0.0, le=45.0)


@dataclass
class SonarConfig:
    # Paper: maximum sensing range 7.5 m; range error 0.002 m and bearing error 0.5 degrees,
    # 95 % maximum errors.
    max_range: float = spec(7.5, gt=0.0)
    range_bound: float = spec(0.002, gt=0.0, le=1.0)
    bearing_bound_deg: float = spec(0.5, gt=0.0, le=45.0)


@dataclass
class RendezvousConfig:
    # Robots observe each other's relative pose within this range (ours: the sonar's 7.5 m).
    max_range: float = spec(7.5, gt=0.0)
    # Authors' simulator (robot-robot observation): x and y each 0.002 m, relative heading
    # 0.2 degrees, 95 % maximum errors.
    xy_bound: float = spec(0.002, gt=0.0, le=1.0)
    theta_bound_deg: float = spec(0.2, gt=0.0, le=45.0)
    # A pair in range adds one rendezvous factor every `interval` steps (ours: 5; a factor each
    # step adds little information over its neighbours and doubles the iSAM2 work while together).
    interval: int = spec(5, ge=1)


@dataclass
class NoiseConfig:
    # Standard deviations per bound, sigma = bound / per_bound. Authors' simulator: 1.96 (each
    # bound is a 95 % maximum error); 1.0 is the `harsh` variant (the bound used as sigma).
    per_bound: float = spec(1.96, ge=0.5, le=10.0)
    # Clip every draw at +-its bound. Authors: clipped (upper side only); ours: both sides, so
    # the noise stays zero-mean and the factor sigma is the clipped Gaussian's std (0.955 sigma).
    clip: bool = True
    # Translation noise: "along" the noisy heading only (authors' simulator), or "isotropic" on
    # body x and y (this project's simulator before it followed the authors; the harsh variant).
    translation: str = spec("along", choices=("along", "isotropic"))
    # Odometry factor sigma of a translation axis that gets no noise (lateral; both on a turn in
    # place), m. Ours: 1e-3, 4 % of the accelerometer's 0.024 m, so the factor claims almost
    # what the truth gives, while its information (1e6) stays within gtsam's comfortable range
    # (the prior on robot 0's first pose is 1e8).
    floor_xy: float = spec(1e-3, gt=0.0, le=1.0)


@dataclass
class SlamConfig:
    # Predecessor: prior on robot 0's first pose only, sigmas 1e-4 m and 1e-6 rad.
    prior_sigma_xy: float = spec(1e-4, gt=0.0)
    prior_sigma_theta: float = spec(1e-6, gt=0.0)
    # iSAM2 relinearisation (gtsam defaults: 0.1 and 10). Ours: relinearise every update when a
    # variable moved more than 0.01, so a loop closure is absorbed at once.
    relinearize_threshold: float = spec(0.01, gt=0.0)
    relinearize_skip: int = spec(1, ge=1)
    # Predecessor used QR; Cholesky is faster and, with our conditioning, gives the same answers.
    factorization: str = spec("CHOLESKY", choices=("CHOLESKY", "QR"))


@dataclass
class ApfConfig:
    # Attraction gain per metre to the goal (conic well), and Khatib repulsion gain.
    attraction: float = spec(1.0, gt=0.0)
    repulsion: float = spec(2.0, ge=0.0)
    # Influence distances: landmarks (from the obstacle surface), walls, teammates (centre to
    # centre), m. Ours: about two steps of look-ahead for obstacles, less for walls and robots.
    influence: float = spec(2.0, gt=0.0)
    wall_influence: float = spec(1.5, gt=0.0)
    robot_influence: float = spec(1.5, gt=0.0)
    # Hard clearance kept after every move, m: to obstacle surfaces and walls, and between robots.
    safety_margin: float = spec(0.3, ge=0.0)
    robot_clearance: float = spec(0.8, ge=0.0)
    # Headings scored per step across [-max_turn, +max_turn] (odd: one is straight on).
    candidates: int = spec(7, ge=3)
    # A goal counts as reached within this distance, m. With 1 m steps and 15 degree turns the
    # turning radius is 3.8 m; 1.5 m lets a robot reach goals it passes near without orbiting.
    goal_radius: float = spec(1.5, gt=0.0)
    # Stuck: no improvement of the best distance to the goal by `progress_min` m in `stuck_steps`.
    stuck_steps: int = spec(15, ge=1)
    progress_min: float = spec(0.5, ge=0.0)


@dataclass
class CommsConfig:
    # Range limit for messages, m; 0 = unlimited. Defaults are perfect communication (the
    # centralised case the paper trains in); the evaluation sweeps degrade them.
    range: float = spec(0.0, ge=0.0)
    drop: float = spec(0.0, ge=0.0, le=1.0)
    delay: int = spec(0, ge=0)


@dataclass
class EpisodeConfig:
    # Paper: an episode ends when a robot has moved more than 300 steps ...
    max_steps: int = spec(300, ge=1)
    # ... or the SLAM RMSE exceeds sigma_max = 1 m ...
    sigma_max: float = spec(1.0, gt=0.0)
    # ... or the exploration ratio reaches eta_min = 0.85.
    eta_min: float = spec(0.85, gt=0.0, le=1.0)


@dataclass
class MappingConfig:
    # Virtual-map cell side, m (predecessor: 2 m).
    cell: float = spec(2.0, ge=0.1, le=100.0)
    # Prior sigma of a never-observed virtual landmark, m (predecessor: 1.2 m).
    prior_sigma: float = spec(1.2, gt=0.0)
    # A keyframe's covariance trace must move by this fraction since it was folded in before the
    # cells it observed are re-folded ("changed materially"). Ours: 10 %, below what a loop
    # closure or rendezvous does (typically -30 % and more) and above relinearisation noise.
    refresh_rtol: float = spec(0.1, ge=0.0)
    # Every k-th pose of a robot is a keyframe: it feeds the covariance layer and enters the
    # exploration graph as a historical pose (every pose feeds the occupancy layer). Ours: 5,
    # chosen by measurement (docs/modelling.md, "Keyframes"): graph and covariances stay within budget
    # late in an episode, and a 7.5 m sensor still sees each cell from several keyframes.
    keyframe_every: int = spec(5, ge=1)


@dataclass
class FrontierConfig:
    # Exploration frontiers: border cells (explored, free, next to unexplored) grouped in blocks
    # of `cluster_cells` x `cluster_cells` cells, one per block, the `max_exploration` nearest kept.
    cluster_cells: int = spec(4, ge=1)
    max_exploration: int = spec(8, ge=1)
    # Revisiting frontiers: a free point `revisit_distance` m from a known landmark (well inside
    # sonar range), for the `max_revisit` landmarks nearest the robot.
    revisit_distance: float = spec(3.0, gt=0.0)
    max_revisit: int = spec(6, ge=0)
    # Ours: only landmarks at least this far from the deciding robot get a revisiting frontier,
    # m (0: every landmark; the sonar range, 7.5 m: only landmarks it does not observe now, so a
    # robot cannot circle a landmark it sees by taking one revisiting frontier after another).
    revisit_min_distance: float = spec(0.0, ge=0.0)
    # Clearance a frontier keeps from any known landmark's surface, m, and the smallest distance
    # from the deciding robot (closer goals would be reached at once), m.
    clearance: float = spec(1.0, ge=0.0)
    min_distance: float = spec(2.0, ge=0.0)
    # The action mask forbids an exploration frontier within this distance of a teammate's
    # current goal, m. Ours: 4 m, half an exploration block (4 cells of 2 m): a frontier that near
    # a teammate's goal is that block's own representative, which the teammate is going to see.
    claim_radius: float = spec(4.0, ge=0.0)


@dataclass
class SimConfig:
    # Paper's predecessor: 3 robots; the starts stored per map bound it (maps.robots).
    team_size: int = spec(3, ge=1, le=8)
    motion: MotionConfig = field(default_factory=MotionConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    sonar: SonarConfig = field(default_factory=SonarConfig)
    rendezvous: RendezvousConfig = field(default_factory=RendezvousConfig)
    slam: SlamConfig = field(default_factory=SlamConfig)
    apf: ApfConfig = field(default_factory=ApfConfig)
    comms: CommsConfig = field(default_factory=CommsConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    frontiers: FrontierConfig = field(default_factory=FrontierConfig)


# --------------------------------------------------------------------------------------------------
# train: the GCN-DQN policy
# --------------------------------------------------------------------------------------------------
@dataclass
class RewardConfig:
    # Paper, Eq. 8: r_step = -1, r_end = -100, r_goal = 300, r_incre = 10.
    r_step: float = -1.0
    r_end: float = -100.0
    r_goal: float = 300.0
    r_incre: float = 10.0
    # Ours (the paper gives none): per metre driven, small beside r_goal (docs/training.md).
    alpha: float = -0.05
    # Ours: per square metre newly sensed, so a fresh sensor swath outweighs the step penalty.
    beta: float = 0.02
    # Ours: local-RMSE decrease that earns r_incre, m; above the RMSE's step-to-step jitter.
    delta_sigma_min: float = spec(0.05, ge=0.0)


@dataclass
class NetConfig:
    # Ours: GCN width and depth, within the CPU training budget (predecessor: 1000 x 2 on a GPU).
    hidden: int = spec(32, ge=1)
    layers: int = spec(3, ge=1)
    # Ours: features are distance / dist_scale (m) and log(1 + trace / trace_scale) (m^2).
    dist_scale: float = spec(40.0, gt=0.0)
    trace_scale: float = spec(0.1, gt=0.0)
    # Ours: edge weight 1 / (1 + d / edge_scale), d the edge length (m).
    edge_scale: float = spec(5.0, gt=0.0)
    # The paper's GCN ("gcn"), or "typed": one weight matrix per edge type (docs/training.md).
    conv: str = spec("gcn", choices=("gcn", "typed"))
    # The paper's one Q per vertex ("q"), or "dueling": a graph value V from the current-pose
    # and mean embeddings plus per-vertex advantages, centred on the allowed frontiers.
    head: str = spec("q", choices=("q", "dueling"))
    # The paper's vertex features with the frontier kind ("paper"), or "landmarks": besides them,
    # per vertex, log(1 + the known landmarks within the sonar range) and 1 / (1 + d /
    # edge_scale), d the distance to the nearest known landmark (docs/training.md); or "clock":
    # besides the paper's, at every vertex, the share of the step budget the team has used and
    # the robot's exploration ratio, so a value can tell how much time a loop still has.
    features: str = spec("paper", choices=("paper", "landmarks", "clock"))
    # The graph's action mask ("all"), or "loops": narrowed to nearest frontier's choice and the
    # allowed revisiting and rendezvous frontiers, in training and evaluation (docs/training.md).
    actions: str = spec("all", choices=("all", "loops"))


@dataclass
class DQNConfig:
    lr: float = spec(5e-4, gt=0.0)
    # Ours: lr falls linearly to lr * this over training (1 = constant); constant drifted down.
    lr_end_fraction: float = spec(0.1, gt=0.0, le=1.0)
    # Ours: decisions per stored transition (n-step targets); 3 had fewer failures than 1.
    n_step: int = spec(3, ge=1)
    # Ours: 0.995 per simulation step (semi-Markov); measured against 0.99 per decision.
    gamma: float = spec(0.995, ge=0.0, le=1.0)
    # What gamma discounts: one "decision", or each simulation "step" a decision took.
    discount: str = spec("step", choices=("decision", "step"))
    batch_size: int = spec(32, ge=1)
    # Ours: more than a paper-config run collects, so nothing is forgotten (20 000 drifted).
    buffer_size: int = spec(50_000, ge=1)
    learning_starts: int = spec(500, ge=0)
    # Ours: decisions between updates; 1 learned better than CleanRL's 4 (docs/training.md).
    train_every: int = spec(1, ge=1)
    target_every: int = spec(500, ge=1)
    max_grad_norm: float = spec(10.0, gt=0.0)
    eps_start: float = spec(1.0, ge=0.0, le=1.0)
    eps_end: float = spec(0.05, ge=0.0, le=1.0)
    # Ours: epsilon decays linearly over this fraction of training (CleanRL: 0.1 to 0.5).
    eps_fraction: float = spec(0.3, gt=0.0, le=1.0)
    # Share of exploratory decisions that take the nearest exploration frontier (0 = uniform).
    explore_guide: float = spec(0.0, ge=0.0, le=1.0)
    # Ours (DQN from demonstrations' large-margin loss, 0 = off): the weight of
    # max_a [Q(a) + margin (a != a_E)] - Q(a_E) beside the TD loss, a_E the nearest exploration
    # frontier of every stored state; `margin` in the learner's scaled reward units.
    margin_weight: float = spec(0.0, ge=0.0)
    margin: float = spec(0.1, ge=0.0)
    # Ours: the margin loss's weight falls linearly to margin_weight * this over training
    # (1 = constant, the paper config); 0 hands the late updates to the TD loss alone.
    margin_end_fraction: float = spec(1.0, ge=0.0, le=1.0)
    # Whose choices the guided exploration and the margin loss follow: "nearest" frontier, or
    # "nearest_revisit" (nearest, but revisiting a landmark while the robot is uncertain, with
    # planners.nearest_revisit's threshold), the "em" planner or "nearest_em" (whose choices,
    # needing the virtual map, the actors record at every decision; planners.em's constants).
    demonstrator: str = spec("nearest", choices=("nearest", "nearest_revisit", "em", "nearest_em"))
    double: bool = True
    # Proportional prioritised replay (Schaul et al. 2016; off: uniform replay), its priority
    # exponent alpha and importance-sampling exponent beta (rising to 1 over training): the
    # paper is silent, these are the original paper's values (docs/training.md).
    prioritized: bool = False
    per_alpha: float = spec(0.6, ge=0.0)
    per_beta: float = spec(0.4, ge=0.0, le=1.0)
    # Ours: the learner's reward scale (logged returns are unscaled); 0.1 failed more often.
    reward_scale: float = spec(0.02, gt=0.0)
    # Ours (1: the paper's reward): the learner's r_incre is the paper's times this, so an
    # accuracy gain can pay for a revisit; the training log's returns are the learner's, the
    # held-out, validation and evaluation returns the paper's (docs/training.md).
    incre_scale: float = spec(1.0, ge=0.0)
    # Ours (0: the paper's reward): the learner's reward also gets k (sigma_prev - sigma) per
    # transition, k per metre of the robot's map RMSE, so the shaped return charges the final
    # error (pipeline/sim/reward.py); training episodes only, like incre_scale.
    sigma_shaping: float = spec(0.0, ge=0.0)
    # Ours (0: the paper's reward): the same charge of the final error, but of the RMSE the robot
    # expects from its covariances (Observation.map_sd), k per metre: the error's expectation
    # over the noise, which a policy observes, not one draw of it; training episodes only.
    belief_shaping: float = spec(0.0, ge=0.0)
    # Ours ("bootstrap": as before): an episode cut at episode.max_steps is, in the learner's
    # targets, either continued from the robots' last states ("bootstrap", the usual reading of
    # a time limit) or ended there ("terminal"), as the paper's return and success end it: no
    # r_goal after the limit. With features "clock" the values can see the limit coming.
    truncation: str = spec("bootstrap", choices=("bootstrap", "terminal"))


@dataclass
class TrainConfig:
    # Training seeds: one cached training (and selection) per seed; the evaluation runs each.
    seeds: list[int] = spec([0], ge=0)
    # Decisions to train for (all robots); the run stops at the end of the round reaching it.
    decisions: int = spec(40_000, ge=1)
    # Episodes collected per round with one published set of weights (docs/training.md).
    episodes_per_round: int = spec(8, ge=1, le=10_000)
    # Ours: collect the next round while the learner updates (one round of policy lag).
    overlap: bool = True
    # Collection processes ("local"; 0 = one per core) or a Dask cluster ("dask" at
    # `scheduler`); the weights never depend on either.
    executor: str = spec("local", choices=("local", "dask"))
    workers: int = spec(0, ge=0, le=256)
    scheduler: str = ""
    # Training map k: SeedSequence([map_base_seed, k]), disjoint from the evaluation maps.
    map_base_seed: int = spec(777_000, ge=0)
    # A curriculum (ours; 0: none): the rounds that start before this many decisions collect on
    # training maps of curriculum_size m with curriculum_landmarks landmarks (by default the
    # 40 m map set's, at the paper's density), the later rounds on the maps section's.
    curriculum_decisions: int = spec(0, ge=0)
    curriculum_size: float = spec(40.0, ge=1.0, le=10_000.0)
    curriculum_landmarks: int = spec(5, ge=0, le=100_000)
    # Held-out maps x episodes for the learning evidence; 5 seeds narrow the interval ~sqrt(5).
    heldout_maps: int = spec(20, ge=1)
    heldout_seeds: int = spec(5, ge=1)
    heldout_base_seed: int = spec(778_000, ge=0)
    # Torch threads for the learner; results do not depend on it beyond floating-point noise.
    threads: int = spec(1, ge=1)
    # Episodes between resumable checkpoints, and between kept weight snapshots.
    checkpoint_every: int = spec(25, ge=1)
    snapshot_every: int = spec(200, ge=1)
    reward: RewardConfig = field(default_factory=RewardConfig)
    net: NetConfig = field(default_factory=NetConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)


@dataclass
class SelectConfig:
    # Ours: the snapshot with the best mean return on 20 validation maps x 3 seeds (own seeds);
    # 10 x 1 followed single -100 events.
    validation_maps: int = spec(20, ge=1)
    validation_seeds: int = spec(3, ge=1)
    validation_base_seed: int = spec(779_000, ge=0)
    # Ours: "return" (the highest mean validation return), or "return_pose" (the lowest mean
    # pose RMSE among the candidates within `return_tolerance` of the highest return;
    # pipeline/agents/selection.py).
    criterion: str = spec("return", choices=("return", "return_pose"))
    return_tolerance: float = spec(10.0, ge=0.0)


# --------------------------------------------------------------------------------------------------
# planners: the classic baselines' constants
# --------------------------------------------------------------------------------------------------
@dataclass
class CostUtilityConfig:
    # Predecessor's CE planner: w_d = 1 per metre, w_t = 10 for a goal on a teammate's; the
    # penalty falls to 0 at `task_radius` m (ours: 15 m, two sensor ranges).
    w_distance: float = spec(1.0, ge=0.0)
    w_task: float = spec(10.0, ge=0.0)
    task_radius: float = spec(15.0, gt=0.0)


@dataclass
class EMConfig:
    # Predecessor's EM utility: u_map + 100 max(1 - eta, 0) u_task + 10 eta u_dist.
    w_task: float = spec(100.0, ge=0.0)
    w_distance: float = spec(10.0, ge=0.0)
    task_radius: float = spec(15.0, gt=0.0)
    # Virtual poses along the way to a candidate, every this many metres (ours: 5 m, a keyframe
    # every 5 steps of 1 m, as the virtual map folds them).
    path_step: float = spec(5.0, gt=0.0)


@dataclass
class NearestRevisitConfig:
    # Ours: revisit the nearest known landmark while the robot's pose covariance trace exceeds
    # this (m^2 + rad^2); 0.6 had the lowest pose RMSE of 0.3-1.0 on the 20 maps at some
    # success and return (docs/training.md, "The revisiting demonstrator").
    trace: float = spec(0.6, gt=0.0)
    # Ours: revisit only a landmark within this distance of the robot, m (0: at any distance);
    # 5-20 m were worse than 0 in success and return and no better in accuracy (docs/training.md).
    radius: float = spec(0.0, ge=0.0)


@dataclass
class NearestPeriodicConfig:
    # Ours: the team's decisions between two scheduled revisits, and the first one; 12 and 3 are
    # the headroom lookahead's schedule, whose departures the rule reads (docs/training.md,
    # "What the lookahead knows"); every 24th and 36th mapped less accurately on the base cell.
    every: int = spec(12, ge=1)
    start: int = spec(3, ge=0)


@dataclass
class NearestEMConfig(EMConfig):
    # Ours: EM decides while the robot's pose covariance trace exceeds this (m^2 + rad^2), nearest
    # frontier otherwise; its EM constants are its own copy of `em`'s. 0.3-1.0 were no better
    # than nearest frontier in both accuracy and return (docs/training.md).
    trace: float = spec(0.6, gt=0.0)


@dataclass
class LearnedCautiousConfig:
    # Ours: the learned policy departs from nearest frontier's choice only where its Q-value
    # leads nearest's by more than this (the network's units, the return x
    # train.dqn.reward_scale: 0.025 is a return of 1.25 in the paper config); 0.025 had the best
    # return of 0.005-0.06 on the base cell, which fresh episodes did not keep (docs/training.md).
    advantage: float = spec(0.025, ge=0.0)


@dataclass
class LearnedLoopsConfig:
    # Ours: `learned_loops` takes its best loop only where that loop's Q-value leads nearest
    # frontier's choice's by more than this (the network's units, as learned_cautious's); below 0
    # it loops more. 0 is its plain greedy choice among nearest's goal and the loops.
    advantage: float = spec(0.0, ge=-1.0, le=1.0)


@dataclass
class PlannersConfig:
    cost_utility: CostUtilityConfig = field(default_factory=CostUtilityConfig)
    nearest_revisit: NearestRevisitConfig = field(default_factory=NearestRevisitConfig)
    nearest_periodic: NearestPeriodicConfig = field(default_factory=NearestPeriodicConfig)
    em: EMConfig = field(default_factory=EMConfig)
    nearest_em: NearestEMConfig = field(default_factory=NearestEMConfig)
    learned_cautious: LearnedCautiousConfig = field(default_factory=LearnedCautiousConfig)
    learned_loops: LearnedLoopsConfig = field(default_factory=LearnedLoopsConfig)


# --------------------------------------------------------------------------------------------------
# evaluate: methods x maps x seeds x team sizes x communication x map sets
# --------------------------------------------------------------------------------------------------


@dataclass
class CommSetting:
    name: str = "perfect"
    range: float = spec(0.0, ge=0.0)     # m, 0 = unlimited
    drop: float = spec(0.0, ge=0.0, le=1.0)
    delay: int = spec(0, ge=0)           # steps


@dataclass
class NoiseSetting:
    # A named noise variant of the grid ("paper" is the sim section's own noise): sim.noise
    # with these fields replaced.
    name: str = "harsh"
    per_bound: float = spec(1.0, ge=0.5, le=10.0)
    clip: bool = False
    translation: str = spec("isotropic", choices=("along", "isotropic"))


@dataclass
class MapSet:
    # Extra evaluation map sets, generated by the maps stage under their own keys: the maps
    # section with `size` and `landmarks` replaced (same density: 20 per 80 m x 80 m).
    name: str = "large"
    size: float = spec(120.0, gt=0.0)
    landmarks: int = spec(45, ge=0)


@dataclass
class Sweep:
    # Extra cells of the grid: every combination of the lists below ("main" is the maps section's
    # set, "perfect" perfect communication, "paper" the sim section's noise). The base cell (all
    # methods, sim.team_size, perfect, main, paper) always runs.
    name: str = "sweep"
    methods: list[str] = spec(["learned", "nearest"])
    team_sizes: list[int] = spec([3], ge=1, le=8)
    comms: list[str] = spec(["perfect"])
    map_sets: list[str] = spec(["main"])
    noises: list[str] = spec(["paper"])
    # Episode seeds per map (0 = evaluate.seeds) and how many training seeds' policies (the
    # first k of train.seeds; 0 = all) its learned cells run: a sweep can be cheaper than the
    # base cell, whose episodes carry the paired comparisons. A cell in several sweeps runs the
    # most any of them asks for.
    seeds: int = spec(0, ge=0)
    train_seeds: int = spec(0, ge=0)


@dataclass
class EvaluateConfig:
    # Names from pipeline/methods.py (checked when the config loads).
    methods: list[str] = spec(["learned", "learned_nocomm", "nearest", "random", "cost_utility",
                               "em"])
    # Evaluation seeds per map (noise streams); episode seeds are shared by all methods, team
    # sizes and communication settings of a (map set, map, seed): comparisons are paired.
    seeds: int = spec(1, ge=1)
    base_seed: int = spec(9_000, ge=0)
    comm_settings: list[CommSetting] = field(default_factory=lambda: [
        CommSetting("range20", range=20.0), CommSetting("drop50", drop=0.5),
        CommSetting("delay10", delay=10)])
    # Noise variants for the noise sweep. Ours: "mid", the authors' model with sigma = bound /
    # 1.4 (half-way in sigma between the paper's and harsh's gyro), and "harsh", the bounds used
    # as sigma on isotropic body-frame translation, unclipped (this project's world before it
    # followed the authors' simulator).
    noise_settings: list[NoiseSetting] = field(default_factory=lambda: [
        NoiseSetting("mid", per_bound=1.4, clip=True, translation="along"),
        NoiseSetting("harsh", per_bound=1.0, clip=False, translation="isotropic")])
    map_sets: list[MapSet] = field(default_factory=list)
    sweeps: list[Sweep] = field(default_factory=list)
    # "local" process pool of `workers` (0 = one per core), or "dask" on the cluster at
    # `scheduler` (needs the optional `distributed` package). Results do not depend on either.
    executor: str = spec("local", choices=("local", "dask"))
    workers: int = spec(0, ge=0, le=256)
    scheduler: str = ""
    # Exit non-zero when any episode failed (the failures are recorded either way).
    strict: bool = False
    # Where the learned methods' weights come from: "trained" (the select stage of each training
    # seed, training first if needed) or "shipped" (the committed policies in `shipped_dir`,
    # <config name>/seed_<s>/, written by `python -m pipeline ship`; no training).
    policies: str = spec("trained", choices=("trained", "shipped"))
    shipped_dir: str = "results/reference/policies"
    # Whose bundles those are: "" for this config's own, else another config's name (a config
    # that differs from it only outside train and select, e.g. paper_sweeps, which adds
    # sweeps to paper's grid, uses paper's policies; the shipped stage checks that they were
    # trained with this config's train and select sections).
    shipped_config: str = ""


# --------------------------------------------------------------------------------------------------
# tables, figures, diff
# --------------------------------------------------------------------------------------------------
@dataclass
class TablesConfig:
    # Bootstrap resamples for the 95 % intervals, and the seed their generators derive from (one
    # generator per interval, from this seed and its labels: `aggregate.interval_stream`).
    bootstrap: int = spec(2000, ge=100, le=1_000_000)
    seed: int = spec(0, ge=0)


@dataclass
class FiguresConfig:
    # Moving-average window (episodes) of the Fig. 4 learning curve.
    smooth: int = spec(20, ge=1)
    # Distance bins of the metric-vs-distance figures, m.
    distance_bin: float = spec(20.0, gt=0.0)
    dpi: int = spec(200, ge=50)
    # Also copy the PNGs to docs/figures/ (the committed copies the README shows; paper only).
    docs: bool = False


@dataclass
class DiffConfig:
    # |new - old| <= atol + rtol |old| passes. Deterministic metrics (maps, non-learned methods)
    # must repeat to round-off on one machine; learned-policy metrics may move with
    # floating-point noise across machines and thread counts, so they get a looser band that
    # still catches a real regression; timings are shown but never flagged.
    rtol: float = spec(1e-6, ge=0.0)
    atol: float = spec(1e-9, ge=0.0)
    learned_rtol: float = spec(0.05, ge=0.0)
    learned_atol: float = spec(0.02, ge=0.0)
    ignore: list[str] = spec(["decision_ms"])


# --------------------------------------------------------------------------------------------------
# bench: `make bench`
# --------------------------------------------------------------------------------------------------
@dataclass
class BenchConfig:
    # Repetitions of each timed block; the median is reported.
    repeats: int = spec(3, ge=1)


# --------------------------------------------------------------------------------------------------
# headroom: `make headroom`
# --------------------------------------------------------------------------------------------------
@dataclass
class HeadroomConfig:
    # Nearest frontier with rollout lookahead (`pipeline.headroom`): every `every`-th decision
    # from decision `start`, each of `candidates` frontiers is tried in `draws` rollouts (the
    # future noise drawn afresh, nearest frontier after) and the best mean `score` is taken.
    start: int = spec(3, ge=0)
    every: int = spec(12, ge=1)
    candidates: int = spec(3, ge=2, le=16)
    draws: int = spec(4, ge=1, le=64)
    score: str = spec("return", choices=("return", "rmse_pose"))
    # Where a rollout starts: the episode's own ground truth ("truth": the planner knows the
    # team's current errors), or a truth drawn from the team's SLAM posterior ("belief": only
    # what the covariances say; `pipeline.belief`).
    state: str = spec("truth", choices=("truth", "belief"))
    # The episodes: the first `maps` maps of the main set, `seeds` episode seeds each (the
    # evaluation's: evaluate.base_seed), the default team size, perfect communication.
    maps: int = spec(20, ge=1)
    seeds: int = spec(1, ge=1)
    workers: int = spec(0, ge=0, le=256)   # processes, 0 = one per core


@dataclass
class ImitationConfig:
    # `python -m pipeline imitate` (`pipeline.lookahead_imitation`): each network's copy is
    # fine-tuned from its trained weights for `epochs` passes (Adam at `lr`, batches of `batch`
    # decisions) over the labels of a `fraction` of the other maps' episodes (drawn with `seed`),
    # logits `scale` x Q over the candidates. Ours: 5, 15 and 40 epochs agreed with the labels
    # equally (docs/training.md, "What the lookahead knows").
    epochs: int = spec(15, ge=1)
    lr: float = spec(3e-4, gt=0.0)
    batch: int = spec(32, ge=1)
    scale: float = spec(50.0, gt=0.0)
    fraction: float = spec(1.0, gt=0.0, le=1.0)
    seed: int = spec(0, ge=0)


@dataclass
class Config:
    # The config's name, set from the file name when loading; used for results/NAME/ folders.
    name: str = "default"
    maps: MapsConfig = field(default_factory=MapsConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    select: SelectConfig = field(default_factory=SelectConfig)
    planners: PlannersConfig = field(default_factory=PlannersConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    tables: TablesConfig = field(default_factory=TablesConfig)
    figures: FiguresConfig = field(default_factory=FiguresConfig)
    diff: DiffConfig = field(default_factory=DiffConfig)
    bench: BenchConfig = field(default_factory=BenchConfig)
    headroom: HeadroomConfig = field(default_factory=HeadroomConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)


# --------------------------------------------------------------------------------------------------
# loading and validation
# --------------------------------------------------------------------------------------------------
def available_configs() -> list[str]:
    return sorted(p.stem for p in CONF_DIR.glob("*.yaml"))


def _omegaconf_message(err: OmegaConfBaseException) -> str:
    key = getattr(err, "full_key", None) or "?"
    msg = str(getattr(err, "msg", "") or err).strip().splitlines()[0]
    if "not in struct" in msg or "Key '" in msg and "not in" in msg:
        parent = key.rsplit(".", 1)[0] if "." in key else ""
        allowed = _keys_of(parent)
        where = f"'{parent}'" if parent else "the top level"
        return f"{key}: unknown key; allowed keys in {where}: {', '.join(allowed)}"
    return f"{key}: {msg}"


def _keys_of(dotted: str) -> list[str]:
    node: Any = Config
    for part in [p for p in dotted.split(".") if p]:
        fields = {f.name: f for f in dataclasses.fields(node)}
        if part not in fields:
            return []
        node = fields[part].type
        if not dataclasses.is_dataclass(node):
            return []
    return [f.name for f in dataclasses.fields(node)]


def _describe(meta: dict) -> str:
    parts = []
    if "choices" in meta:
        parts.append("one of " + ", ".join(map(str, meta["choices"])))
    for k, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
        if k in meta:
            parts.append(f"{sym} {meta[k]}")
    return " and ".join(parts)


def _check_ranges(obj: Any, prefix: str = "") -> None:
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            _check_ranges(value, key + ".")
            continue
        if isinstance(value, list) and value and dataclasses.is_dataclass(value[0]):
            for i, item in enumerate(value):
                _check_ranges(item, f"{key}[{i}].")
            continue
        meta = f.metadata
        if not meta:
            continue
        values = value if isinstance(value, list) else [value]
        for v in values:
            bad = False
            if "choices" in meta and v not in meta["choices"]:
                bad = True
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                if isinstance(v, float) and not math.isfinite(v):
                    bad = True
                bad |= "ge" in meta and not v >= meta["ge"]
                bad |= "gt" in meta and not v > meta["gt"]
                bad |= "le" in meta and not v <= meta["le"]
                bad |= "lt" in meta and not v < meta["lt"]
            if bad:
                raise ConfigError(f"{key} = {value!r}: allowed values are {_describe(meta)}")


def _check_placeable(key: str, count: int, usable: float, spacing: float) -> None:
    # Random sequential placement of discs saturates near 0.547 coverage; stay well below it so the
    # dart throwing always succeeds.
    cap = int(0.35 * (usable + spacing) ** 2 / (math.pi * (spacing / 2.0) ** 2))
    if count > cap:
        raise ConfigError(f"{key} = {count}: cannot be placed at maps.min_spacing = {spacing} m "
                          f"in a {usable:g} m square; allowed at most {cap}")


# The largest smallest distance between n points of a planar set of diameter 1 (n <= 8): 1, 1,
# 1/sqrt(2) (square), 1/golden ratio (pentagon), 1/(2 sin 72 deg), 1/2, 0.4450 (Bateman-Erdos
# and Bateman's n = 8 value). n starts pairwise within start_max_distance are at most this
# times start_max_distance apart.
SPREAD_RATIO = {1: 1.0, 2: 1.0, 3: 1.0, 4: 1 / math.sqrt(2), 5: 2 / (1 + math.sqrt(5)),
                6: 1 / (2 * math.sin(math.radians(72))), 7: 0.5, 8: 0.4450}


def _check_consistency(cfg: Config) -> None:
    """Checks that span several keys: things that cannot be placed or cannot work together."""
    m = cfg.maps
    usable = m.size - 2.0 * m.boundary_band
    if usable <= 0:
        raise ConfigError(f"maps.boundary_band = {m.boundary_band}: must be < maps.size / 2 "
                          f"= {m.size / 2}")
    if m.min_spacing <= 2.0 * m.landmark_radius:
        raise ConfigError(f"maps.min_spacing = {m.min_spacing}: must exceed twice "
                          f"maps.landmark_radius ({2 * m.landmark_radius}) so obstacles never touch")
    _check_placeable("maps.landmarks", m.landmarks, usable, m.min_spacing)
    if cfg.sim.team_size > m.robots:
        raise ConfigError(f"sim.team_size = {cfg.sim.team_size}: must be <= maps.robots = "
                          f"{m.robots}, the starts stored per map")
    if m.start_max_distance > min(cfg.sim.sonar.max_range, cfg.sim.rendezvous.max_range):
        raise ConfigError(f"maps.start_max_distance = {m.start_max_distance}: must be <= the "
                          f"sensing range ({cfg.sim.rendezvous.max_range} m) so that robot 0 "
                          f"observes every teammate at the start")
    t = cfg.train
    if len({m.base_seed, t.map_base_seed, t.heldout_base_seed,
            cfg.select.validation_base_seed}) < 4:
        raise ConfigError(f"train.map_base_seed = {t.map_base_seed}: training, held-out "
                          f"(train.heldout_base_seed), validation (select.validation_base_seed) "
                          f"and evaluation (maps.base_seed) maps must come from different base "
                          f"seeds")
    cells = t.curriculum_size / cfg.sim.mapping.cell
    if t.curriculum_decisions and abs(cells - round(cells)) > 1e-9:
        raise ConfigError(f"train.curriculum_size = {t.curriculum_size}: must be a multiple of "
                          f"sim.mapping.cell = {cfg.sim.mapping.cell}")
    if abs(m.size / cfg.sim.mapping.cell - round(m.size / cfg.sim.mapping.cell)) > 1e-9:
        raise ConfigError(f"sim.mapping.cell = {cfg.sim.mapping.cell}: must divide maps.size "
                          f"= {m.size}")
    ev = cfg.evaluate
    if not t.seeds or len(set(t.seeds)) != len(t.seeds):
        raise ConfigError(f"train.seeds = {t.seeds}: allowed values are a non-empty list of "
                          "distinct seeds >= 0")
    if not ev.methods:
        raise ConfigError("evaluate.methods = []: name at least one method of "
                          "pipeline/methods.py (the base cell of the grid)")
    if ev.shipped_config and ev.shipped_config not in available_configs():
        raise ConfigError(f"evaluate.shipped_config = {ev.shipped_config}: allowed values are "
                          f"empty (this config's own bundles) or a config of pipeline/conf/: "
                          f"{', '.join(available_configs())}")
    for i, sw in enumerate(ev.sweeps):
        for label in ("methods", "team_sizes", "comms", "map_sets", "noises"):
            if not getattr(sw, label):
                raise ConfigError(f"evaluate.sweeps[{i}].{label} = []: a sweep needs at "
                                  f"least one value of each list")
    from pipeline.methods import POLICIES
    for key, names in [("evaluate.methods", ev.methods)] + [
            (f"evaluate.sweeps[{i}].methods", sw.methods) for i, sw in enumerate(ev.sweeps)]:
        for name in names:
            if name not in POLICIES:
                raise ConfigError(f"{key}: '{name}' is not a method; allowed: "
                                  f"{', '.join(POLICIES)} (add new ones in pipeline/methods.py)")
    comm_names = ["perfect"] + [c.name for c in ev.comm_settings]
    set_names = ["main"] + [m.name for m in ev.map_sets]
    noise_names = ["paper"] + [n.name for n in ev.noise_settings]
    for label, names in (("comm_settings", comm_names), ("map_sets", set_names),
                         ("noise_settings", noise_names)):
        if len(set(names)) != len(names):
            raise ConfigError(f"evaluate.{label}: names must be unique and not "
                              f"'{names[0]}'; got {', '.join(names[1:])}")
    for i, sw in enumerate(ev.sweeps):
        for c in sw.comms:
            if c not in comm_names:
                raise ConfigError(f"evaluate.sweeps[{i}].comms: '{c}' is not a comm setting; "
                                  f"allowed: {', '.join(comm_names)}")
        for ms in sw.map_sets:
            if ms not in set_names:
                raise ConfigError(f"evaluate.sweeps[{i}].map_sets: '{ms}' is not a map set; "
                                  f"allowed: {', '.join(set_names)}")
        for nz in sw.noises:
            if nz not in noise_names:
                raise ConfigError(f"evaluate.sweeps[{i}].noises: '{nz}' is not a noise setting; "
                                  f"allowed: {', '.join(noise_names)}")
        for n in sw.team_sizes:
            if n > m.robots:
                raise ConfigError(f"evaluate.sweeps[{i}].team_sizes: {n} exceeds maps.robots "
                                  f"= {m.robots}, the starts stored per map")
    for i, ms in enumerate(ev.map_sets):
        if ms.size - 2 * m.boundary_band <= 0:
            raise ConfigError(f"evaluate.map_sets[{i}].size = {ms.size}: must exceed twice "
                              f"maps.boundary_band")
        _check_placeable(f"evaluate.map_sets[{i}].landmarks", ms.landmarks,
                         ms.size - 2 * m.boundary_band, m.min_spacing)
    if cfg.sim.apf.candidates % 2 == 0:
        raise ConfigError(f"sim.apf.candidates = {cfg.sim.apf.candidates}: must be odd")
    if m.robots > 1 and m.start_min_distance >= m.start_max_distance:
        raise ConfigError(f"maps.start_min_distance = {m.start_min_distance}: must be < "
                          f"maps.start_max_distance = {m.start_max_distance}")
    ratio = SPREAD_RATIO.get(m.robots, 0.0)
    if m.robots > 1 and m.start_min_distance > ratio * m.start_max_distance:
        raise ConfigError(f"maps.start_min_distance = {m.start_min_distance}: {m.robots} robots "
                          f"pairwise within maps.start_max_distance = {m.start_max_distance} m "
                          f"can be at most {ratio * m.start_max_distance:.3g} m apart")


def _apply_indexed(merged, key: str, value: str) -> None:
    head, _, rest = key.partition("[")
    index, _, tail = rest.partition("]")
    node = OmegaConf.select(merged, head)
    if not OmegaConf.is_list(node) or not index.isdigit():
        raise ConfigError(f"{key}: '{head}' is not a list of sections; write {head}=<value>")
    if int(index) >= len(node):
        raise ConfigError(f"{key}: {head} has {len(node)} entries (indices 0-{len(node) - 1})")
    parsed = OmegaConf.from_dotlist([f"v={value}"]).v
    OmegaConf.update(merged, key, parsed, merge=True)


def load_config(name: str, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """The validated config `name` (a file in pipeline/conf/) with dotted overrides applied."""
    if name not in available_configs():
        raise ConfigError(f"--config {name}: no such config; available: "
                          f"{', '.join(available_configs())} (a name in pipeline/conf/, "
                          f"not a path)")
    path = CONF_DIR / f"{name}.yaml"
    for item in overrides:
        if "=" not in item or item.startswith("="):
            raise ConfigError(f"{item}: overrides are written key=value, e.g. maps.count=5")
    plain = [o for o in overrides if "[" not in o.split("=", 1)[0]]
    indexed = [o for o in overrides if "[" in o.split("=", 1)[0]]
    try:
        merged = OmegaConf.merge(OmegaConf.structured(Config), *_config_files(name),
                                 OmegaConf.from_dotlist(plain))
        for item in indexed:      # an element of a list of sections: evaluate.sweeps[0].methods
            _apply_indexed(merged, *item.split("=", 1))
        merged.name = name
        cfg = OmegaConf.to_object(merged)
    except ConfigError:
        raise
    except OmegaConfBaseException as err:
        raise ConfigError(_omegaconf_message(err)) from None
    except Exception as err:  # YAML syntax errors and the like
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError(f"{path.name}: {first}") from None
    _check_ranges(cfg)
    _check_consistency(cfg)
    return cfg


def _config_files(name: str, seen: tuple[str, ...] = ()) -> list:
    """The YAML of config `name`, preceded by that of its `base:` (a config that differs from
    another in a few keys names it as its base and lists only those keys)."""
    if name in seen:
        raise ConfigError(f"{name}.yaml: base configs form a cycle ({' -> '.join(seen + (name,))})")
    if name not in available_configs():
        raise ConfigError(f"{seen[-1]}.yaml: base: {name}: no such config; available: "
                          f"{', '.join(available_configs())}")
    node = OmegaConf.load(CONF_DIR / f"{name}.yaml")
    base = node.pop("base", None) if isinstance(node, DictConfig) else None
    return (_config_files(str(base), seen + (name,)) if base else []) + [node]


def section(cfg: Config, dotted: str) -> dict:
    """A config section (e.g. 'maps' or 'sim.sonar') as a plain dict, for hashing and manifests."""
    node: Any = cfg
    for part in dotted.split("."):
        node = getattr(node, part)
    if dataclasses.is_dataclass(node):
        return dataclasses.asdict(node)
    return node


def to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def params_from(cls, source, **given):
    """An instance of the library dataclass `cls` with every field not in `given` read by name
    from the config section `source` (the one copy from config to library parameters). A field
    neither given nor in the section is an error."""
    fields = [f for f in dataclasses.fields(cls) if f.name not in given]
    names = [f.name for f in fields]
    missing = [f.name for f in fields if not hasattr(source, f.name)
               and f.default is dataclasses.MISSING]
    if missing:
        raise TypeError(f"{cls.__name__}: no config value for {', '.join(missing)}")
    return cls(**{n: getattr(source, n) for n in names if hasattr(source, n)}, **given)


def with_seed(cfg: Config, seed: int) -> Config:
    """`cfg` as the config of its one training run with `seed` (train.seeds = [seed])."""
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seeds=[seed]))
