"""Contact monitoring for the pick-and-place primitive: what counts as a collision, phase by phase.

Rules (read every few physics steps): a robot link touching the shelf or a fixture is a collision;
a robot link touching an object before the grasp is remembered (link and phase), and becomes a
collision once the grasp is known to be on another object; after the grasp, touching any object
but the grasped one is a collision; while the object is carried, its own contacts with the shelf,
fixtures or other objects are collisions, except with the bodies allowed for the current phase
(what it stood on or leaned against, during the lift).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from dreamgrasp_env.sim.bullet import BodyKind, BulletSim


@dataclass(frozen=True)
class BodyRef:
    """One side of a contact as data: the body's kind (a `BodyKind` value), its instance id (objects; None
    otherwise), its label (an object's label, else the registry name, "robot" for the arm) and the robot link."""

    kind: str
    id: int | None = None
    label: str | None = None
    link: str | None = None

    @property
    def name(self) -> str:
        """The body without its instance id, as failure tables group it: "beer bottle", "shelf/board",
        "robot/panda_leftfinger"."""
        return f"{self.label}/{self.link}" if self.link else str(self.label)

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Contact:
    """A forbidden contact between `a` (a robot link or the carried object) and `b`, and the phase it happened
    in (for a touch before the grasp: the phase of the touch, not the phase the grasp was found in)."""

    a: BodyRef
    b: BodyRef
    phase: str
    early: bool = False  # a robot link touched an object before the grasp (a collision once the grasp is known)

    def as_dict(self) -> dict:
        return {"a": self.a.as_dict(), "b": self.b.as_dict(), "phase": self.phase, "early": self.early}


class Collision(Exception):
    """Forbidden contacts; `contacts` holds them as data, `pairs` the two sides' readable names (sorted,
    unique), and the message is made from those names."""

    def __init__(self, contacts: list[Contact], names: list[tuple[str, str]]):
        super().__init__(", ".join(f"{a} - {b}" for a, b in names))
        self.contacts = contacts
        self.pairs = names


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
        self.touched: dict[int, tuple[BodyRef, str]] = {}  # object -> (robot link, phase) of its first touch

    def _name(self, body: int) -> str:
        return self.sim.name_of(body)

    def _ref(self, body: int) -> BodyRef:
        entry = self.sim.body(body)
        return BodyRef(entry.kind.value, entry.instance_id, entry.label or entry.name)

    def _link(self, link: int) -> BodyRef:
        return BodyRef(BodyKind.ROBOT.value, None, "robot", self.link_names[link])

    @staticmethod
    def _raise(found: dict[tuple[str, str], Contact], in_order: bool = False) -> None:
        """Raise `Collision` for `found` (readable names -> contact), sorted by name unless `in_order`."""
        names = list(found) if in_order else sorted(found)
        raise Collision([found[n] for n in names], names)

    def check(self) -> None:
        found: dict[tuple[str, str], Contact] = {}  # readable names -> the contact (first one per pair)
        for p in self.client.getContactPoints(bodyA=self.robot):
            other, link = p[2], p[3]
            if other in self.static:
                found.setdefault(
                    (f"robot/{self.link_names[link]}", self._name(other)),
                    Contact(self._link(link), self._ref(other), self.phase),
                )
            elif other in self.objects:
                if self.grasped is None:
                    self.touched.setdefault(other, (self._link(link), self.phase))  # first touch
                elif other != self.grasped:
                    found.setdefault(
                        (f"robot/{self.link_names[link]}", self._name(other)),
                        Contact(self._link(link), self._ref(other), self.phase),
                    )
        g = self.grasped
        if g is not None and self.carry:
            for p in self.client.getContactPoints(bodyA=g):
                other = p[2]
                if other == self.robot or other in self.allowed:
                    continue
                if other in self.static or other in self.objects:
                    found.setdefault(
                        (self._name(g), self._name(other)), Contact(self._ref(g), self._ref(other), self.phase)
                    )
        if found:
            self._raise(found)

    def grasp(self, body: int) -> None:
        """The fingers hold `body`: earlier touches of other objects become a collision; the lift may
        touch what the object stood on or leaned against (and the board)."""
        self.grasped = body
        late = {b: t for b, t in self.touched.items() if b != body}
        if late:  # touched on the way in, before the grasp: which link, and when
            self._raise(
                {
                    (f"{link.name} (during {phase})", self._name(b)): Contact(link, self._ref(b), phase, early=True)
                    for b, (link, phase) in late.items()
                },
                in_order=True,
            )
        self.allowed = {p[2] for p in self.client.getContactPoints(bodyA=body)} | {self.sim.body_id("shelf/board")}
        self.carry = True
