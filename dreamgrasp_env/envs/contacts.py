"""Contact monitoring for the pick-and-place primitive: what counts as a collision, phase by phase.

Rules (read every few physics steps): a robot link touching the shelf or a fixture is a collision;
a robot link touching an object before the grasp is remembered (link and phase), and becomes a
collision once the grasp is known to be on another object; after the grasp, touching any object
but the grasped one is a collision; while the object is carried, its own contacts with the shelf,
fixtures or other objects are collisions, except with the bodies allowed for the current phase
(what it stood on or leaned against, during the lift).
"""

from __future__ import annotations

from dreamgrasp_env.sim.bullet import BodyKind, BulletSim


class Collision(Exception):
    """A forbidden contact; `pairs` names the two sides of each (sorted, unique)."""

    def __init__(self, pairs: list[tuple[str, str]]):
        super().__init__(", ".join(f"{a} - {b}" for a, b in pairs))
        self.pairs = pairs


class ContactMonitor:
    """Contact state of one executed primitive; `check()` raises `Collision` on a forbidden contact."""

    def __init__(self, sim: BulletSim, robot_body: int, link_names: dict[int, str], object_bodies: set[int]) -> None:
        self.sim = sim
        self.client = sim.client
        self.robot = robot_body
        self.link_names = link_names
        self.objects = set(object_bodies)
        self.static = sim.ids(BodyKind.SHELF, BodyKind.FIXTURE)  # the floor is not monitored
        self.phase = "move to pre-grasp"
        self.grasped: int | None = None
        self.allowed: set[int] = set()  # bodies the carried object may touch in this phase
        self.carry = False  # the grasped object's own contacts are monitored
        self.touched: dict[int, tuple[str, str]] = {}  # object -> (robot link, phase) of its first touch

    def _name(self, body: int) -> str:
        return self.sim.name_of(body)

    def check(self) -> None:
        pairs = []
        for p in self.client.getContactPoints(bodyA=self.robot):
            other, link = p[2], f"robot/{self.link_names[p[3]]}"
            if other in self.static:
                pairs.append((link, self._name(other)))
            elif other in self.objects:
                if self.grasped is None:
                    self.touched.setdefault(other, (link, self.phase))  # first touch
                elif other != self.grasped:
                    pairs.append((link, self._name(other)))
        g = self.grasped
        if g is not None and self.carry:
            for p in self.client.getContactPoints(bodyA=g):
                other = p[2]
                if other == self.robot or other in self.allowed:
                    continue
                if other in self.static or other in self.objects:
                    pairs.append((self._name(g), self._name(other)))
        if pairs:
            raise Collision(sorted(set(pairs)))

    def grasp(self, body: int) -> None:
        """The fingers hold `body`: earlier touches of other objects become a collision; the lift may
        touch what the object stood on or leaned against (and the board)."""
        self.grasped = body
        late = {b: t for b, t in self.touched.items() if b != body}
        if late:  # touched on the way in, before the grasp: which link, and when
            raise Collision([(f"{link} (during {phase})", self._name(b)) for b, (link, phase) in late.items()])
        self.allowed = {p[2] for p in self.client.getContactPoints(bodyA=body)} | {self.sim.body_id("shelf/board")}
        self.carry = True
