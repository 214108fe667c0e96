"""One SLAM estimator per robot, holding what that robot has measured or received (decentralised
estimation, for imperfect communication).

Every measurement is a record in its robot's log: odometry, landmark observations (from the
newest pose) and rendezvous observations (robot a of robot b, both at their newest poses; made by
the lower-numbered robot of a pair). Robot r's estimator (a `TeamSlam` over every robot's keys)
holds r's own records and, of each teammate s, the records up to the count named in the newest
message from s that reached r: a message carries the length of its sender's log, so a later
message that gets through brings everything a dropped one would have, and with a delay of d steps
r holds exactly the records s made up to step t - d. Only a robot's own records travel (nothing is
relayed).

Records enter an estimator in a canonical order, (step, kind, sender), kinds ordered odometry,
landmarks, rendezvous: the order in which the joint graph receives the same factors, so with
nothing dropped or delayed every estimator equals the joint one.

A rendezvous observation ties two robots' poses: robot r can add it only once both poses are in
its graph. Until then it waits (in `pending`) and is added in the update in which the missing
teammate's poses arrive; with no communication at all, robot a's observations of b never enter
a's graph (b's poses after the start never reach it).

Every estimator starts from the same initialisation (robot 0's prior and its rendezvous with each
teammate at the start, when the team is together and shares it).
"""

from dataclasses import dataclass

import numpy as np

from pipeline.mapping.slam import SlamParams, TeamSlam
from pipeline.noise import NoiseModel

ODOMETRY, LANDMARKS, RENDEZVOUS = 0, 1, 2


@dataclass(frozen=True)
class Record:
    t: int          # team step of the measurement
    kind: int       # ODOMETRY, LANDMARKS or RENDEZVOUS
    robot: int      # who measured it
    data: tuple     # odometry (z, distance); landmarks (ids, bearings, ranges);
                    # rendezvous (b, z, index of a's pose, index of b's pose)


class RobotEstimators:
    def __init__(self, n: int, noise: NoiseModel, params: SlamParams):
        self.n = n
        self.slams = [TeamSlam(n, noise, params, own=r) for r in range(n)]
        self.logs: list[list[Record]] = [[] for _ in range(n)]
        # records of robot s in robot r's graph (its own: all of them, at each update)
        self.cursor = np.zeros((n, n), int)
        self.pending: list[list[Record]] = [[] for _ in range(n)]  # rendezvous r cannot add yet
        self.t = 0
        self._own_poses = [1] * n   # poses each robot has of itself (after the start)

    # -- measurements ----------------------------------------------------------------------------
    def initialize(self, start0: np.ndarray, observed: np.ndarray, z: np.ndarray) -> None:
        for slam in self.slams:
            slam.initialize(start0, observed, z)

    def add_odometry(self, r: int, z: np.ndarray, distance: float) -> None:
        self.logs[r].append(Record(self.t, ODOMETRY, r, (np.asarray(z, float).copy(),
                                                         float(distance))))
        self._own_poses[r] += 1

    def add_landmarks(self, r: int, ids: np.ndarray, bearings: np.ndarray,
                      ranges: np.ndarray) -> None:
        if len(ids):
            self.logs[r].append(Record(self.t, LANDMARKS, r, (np.array(ids), np.array(bearings),
                                                              np.array(ranges))))

    def add_rendezvous(self, a: int, b: int, z: np.ndarray) -> None:
        self.logs[a].append(Record(self.t, RENDEZVOUS, a, (b, np.asarray(z, float).copy(),
                                                           self._own_poses[a] - 1,
                                                           self._own_poses[b] - 1)))

    def newest_pose(self, r: int) -> int:
        """Index of robot r's newest pose (its own count, whatever r's graph holds yet)."""
        return self._own_poses[r] - 1

    def log_length(self, r: int) -> int:
        return len(self.logs[r])

    # -- exchange and solve ----------------------------------------------------------------------
    def update(self, t: int, heard: list[dict[int, int]]) -> list[dict[int, np.ndarray]]:
        """Close step t: robot r ingests its own new records and, of each teammate s, the
        records up to `heard[r][s]` (the log length in the newest message from s that r holds),
        then every estimator is solved. Per robot, the initial estimates of the landmarks new to
        its graph, {id: (2,)}."""
        new_landmarks = []
        for r in range(self.n):
            counts = {s: c for s, c in heard[r].items() if s != r}
            counts[r] = len(self.logs[r])
            batch = []
            for s in sorted(counts):
                lo = self.cursor[r, s]
                if counts[s] > lo:
                    batch.extend(self.logs[s][lo:counts[s]])
                    self.cursor[r, s] = counts[s]
            # stable: a robot's records of one step and kind stay in its log's order
            batch.sort(key=lambda rec: (rec.t, rec.kind, rec.robot))
            slam = self.slams[r]
            before = set(slam.landmarks)
            for rec in batch:
                self._add(r, rec)
            self.pending[r] = [rec for rec in self.pending[r] if not self._try_rendezvous(r, rec)]
            new_landmarks.append({j: slam.pending_point(j)
                                  for j in sorted(set(slam.landmarks) - before)})
        for slam in self.slams:
            slam.update()
        self.t = t + 1
        return new_landmarks

    def _add(self, r: int, rec: Record) -> None:
        slam = self.slams[r]
        if rec.kind == ODOMETRY:
            slam.add_odometry(rec.robot, *rec.data)
        elif rec.kind == LANDMARKS:
            slam.add_landmarks(rec.robot, *rec.data)
        elif not self._try_rendezvous(r, rec):
            self.pending[r].append(rec)

    def _try_rendezvous(self, r: int, rec: Record) -> bool:
        b, z, ia, ib = rec.data
        slam = self.slams[r]
        if slam.n_poses[rec.robot] <= ia or slam.n_poses[b] <= ib:
            return False
        slam.add_between(rec.robot, ia, b, ib, z)
        return True
