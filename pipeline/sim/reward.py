"""The paper's reward, Eq. 8-9, for one robot's transition from one decision to its next.

    r_base = r_step + alpha (d_t - d_{t-1}) + beta (s_t - s_{t-1})
    r      = r_base + r_end    if sigma_t > sigma_max
             r_base + r_goal   elif eta_t >= eta_min
             r_base + r_incre  elif sigma_{t-1} - sigma_t > delta_sigma_min
             r_base            otherwise

d: distance the robot travelled (m), s: area it explored (m^2), sigma: RMSE of its local SLAM map
(m), eta: the exploration ratio that ends the episode (the team's).

Beyond the paper, for a learner only: `sigma_shaping` k adds k (sigma_{t-1} - sigma_t) to every
transition (0, the paper's reward, adds nothing). Over a robot's decisions these terms sum to
k (sigma_0 - sigma_T): without discounting, the shaped return charges the map's final error
itself, where r_incre pays only drops above delta_sigma_min and a growing error costs nothing
until sigma_max. `belief_shaping` k adds k (sd_{t-1} - sd_t) with sd the local map's RMSE the
robot expects from its own covariances (`Observation.map_sd`): the same charge of the final error,
but of its expectation over the noise, which a policy can observe, rather than of one draw of it.

The paper writes eta_t > eta_min in Eq. 8 and calls eta_min "the minimum final exploration ratio
for a successful exploration"; the episode ends, and counts as a success, at eta >= eta_min.
`explored` is that one comparison, used by the reward, the episode's end and the evaluation, so
an episode that ends explored always pays r_goal.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class RewardParams:
    r_step: float
    r_end: float
    r_goal: float
    r_incre: float
    sigma_max: float
    eta_min: float
    alpha: float
    beta: float
    delta_sigma_min: float
    sigma_shaping: float = 0.0
    belief_shaping: float = 0.0


def explored(eta: float, eta_min: float) -> bool:
    """Whether exploration ratio `eta` completes the mission."""
    return eta >= eta_min


def reward(p: RewardParams, d_prev: float, d: float, s_prev: float, s: float,
           sigma_prev: float, sigma: float, eta: float, sd_prev: float = 0.0,
           sd: float = 0.0) -> float:
    base = p.r_step + p.alpha * (d - d_prev) + p.beta * (s - s_prev)
    if p.sigma_shaping:
        base += p.sigma_shaping * (sigma_prev - sigma)
    if p.belief_shaping:
        base += p.belief_shaping * (sd_prev - sd)
    if sigma > p.sigma_max:
        return base + p.r_end
    if explored(eta, p.eta_min):
        return base + p.r_goal
    if sigma_prev - sigma > p.delta_sigma_min:
        return base + p.r_incre
    return base
