"""Communication between robots: range limit, message drops and delay.

Every team step each robot broadcasts one message (a payload chosen by the caller). A message from
s to r is sent only if r is within `range_m` of s at sending time (0 = unlimited), is dropped with
probability `drop`, and otherwise arrives `delay` steps later. Each robot keeps, per teammate, the
newest message it has received. `drop = 0, delay = 0, range_m = 0` is perfect communication: the
centralised case, where every robot knows what every teammate knew at this very step.

Drops are drawn from the comm generator for every ordered pair every step, so the stream does not
depend on who happened to be in range.
"""

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.geometry import norms


@dataclass(frozen=True)
class CommParams:
    range_m: float   # 0 = unlimited
    drop: float      # probability that a message is lost
    delay: int       # steps between sending and delivery

    @property
    def perfect(self) -> bool:
        return self.range_m == 0 and self.drop == 0 and self.delay == 0


@dataclass(frozen=True)
class Message:
    sender: int
    sent: int        # team step at which it was sent
    payload: Any


class Comms:
    def __init__(self, n_robots: int, params: CommParams, rng: np.random.Generator):
        self.n = n_robots
        self.p = params
        self.rng = rng
        self.in_transit: deque[tuple[int, int, Message]] = deque()  # (due step, receiver, msg)
        self.latest: list[dict[int, Message]] = [dict() for _ in range(n_robots)]

    def step(self, t: int, positions: np.ndarray, payloads: list[Any]) -> None:
        """Send this step's messages and deliver every message due at step t."""
        n = self.n
        lost = self.rng.uniform(size=(n, n)) < self.p.drop
        if self.p.range_m > 0:
            d = norms(positions[:, None, :2] - positions[None, :, :2])
            reach = d <= self.p.range_m
        else:
            reach = np.ones((n, n), bool)
        for s in range(n):
            msg = Message(s, t, payloads[s])
            for r in range(n):
                if r != s and reach[s, r] and not lost[s, r]:
                    self.in_transit.append((t + self.p.delay, r, msg))
        while self.in_transit and self.in_transit[0][0] <= t:
            _, r, msg = self.in_transit.popleft()
            prev = self.latest[r].get(msg.sender)
            if prev is None or prev.sent < msg.sent:
                self.latest[r][msg.sender] = msg

    def known(self, robot: int) -> dict[int, Message]:
        """The newest message robot `robot` holds from each teammate it has heard from."""
        return self.latest[robot]
