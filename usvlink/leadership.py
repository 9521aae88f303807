"""Who leads the formation: a pure state machine, one per agent (`usvlink fleet` process).

Every agent decides from what it sees (its own vessels, the peers' bus states and liveliness, the
formation references leaders publish) and the same rules, so agents that see the same agree:

- Succession is the config's vessel order. Term 1 is led by the first vessel.
- The leader has failed when it is not alive (its liveliness token is gone or its bus state is
  older than ``timeout_s``), is hands-off (the operator has it), or has not been steerable (stale,
  a failsafe, its position in doubt, not steered by its agent) for ``timeout_s``.
- Then the next vessel in succession after it (cyclically) that is steerable and alive leads, with
  term + 1, from where it is; its agent re-slots the followers with the least total travel (an
  optimal assignment) and publishes the reference. Other agents wait for that reference meanwhile.
- A vessel that comes back joins as a follower: a later term is never given back, and the leader
  gives it the free slot nearest to it.
- No split brain: an agent that sees fewer than a majority of the fleet's vessels alive (its own
  always count: they are on its side of any partition) does not lead, and holds station. A
  reference of a later term wins; of the same term, the leader earlier in succession wins; a
  reference of an earlier term than ours is never followed.
- An agent with peers listens for ``timeout_s`` before it leads, at the start and whenever it is
  back among a majority, so that one restarted or cut off hears the term the others went on with
  (their references, and the leader and term in every peer's bus state) before it would lead an
  older one; not leading, it follows a leader of its own term rather than compete.

No clock: times are mission seconds, given. Times, ids and statuses in, events (texts) out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from usvlink.planner.assignment import min_cost_assignment
from usvlink.planner.formation import world_slots

ROW = "row"                            # usvlink.tick.ROW: steered this tick
FINAL_STATUSES = ("hands-off",)        # the vessel will not be steered again: no grace


@dataclass(frozen=True)
class Reference:
    """A formation reference as a leader's agent published it (usvlink.bus.schema.Formation), in the
    local frame: who leads in which term, its goal, the planned heading and the slot table."""

    leader_id: str
    term: int
    seq: int
    goal_index: int
    heading_rad: float
    leader_at_goal: bool
    slots: Optional[dict] = None  # vessel id -> slot number (0-based, the config's formation slots)


def default_slots(order: list) -> dict:
    """Term 1: each vessel after the leader in the slot of its place in the config."""
    return {vid: k for k, vid in enumerate(order[1:])}


class Leadership:
    __slots__ = ("order", "rank", "timeout_s", "leader_id", "term", "slots", "quorum", "leading", "reference",
                 "down_since", "seen", "started_s", "startup_grace_s", "listen_first", "listen_until", "stale_references", "changes", "deposed")

    def __init__(self, order: list, own: set, timeout_s: float, startup_grace_s: Optional[float] = None):
        """``startup_grace_s``: how long the first leader may take to be heard of at all (default
        ``timeout_s``; agents start up at their own pace)."""
        self.order = list(order)
        self.startup_grace_s = timeout_s if startup_grace_s is None else max(startup_grace_s, timeout_s)
        self.rank = {vid: k for k, vid in enumerate(self.order)}
        self.timeout_s = timeout_s
        self.leader_id = self.order[0]
        self.term = 1
        self.slots = default_slots(self.order)
        self.quorum = False
        self.leading = False      # one of ours leads, and we may lead (a majority alive)
        self.reference: Optional[Reference] = None  # the current leader's newest, when a peer leads
        self.down_since: dict = {}  # vessel id -> when it was first seen not steerable (this spell)
        self.seen: set = set()    # vessels seen steerable and alive at least once
        self.started_s: Optional[float] = None
        self.listen_first = not set(order) <= set(own)  # with peers: hear the bus before leading
        self.listen_until = -math.inf
        self.stale_references = 0  # references of an earlier term, ignored
        self.changes = 0           # leader changes so far
        self.deposed = False       # the leader has failed in our view: it does not lead this term again

    # ------------------------------------------------------------ what a vessel is, as we see it
    def _failed(self, m, t_s: float) -> Optional[str]:
        """Why member ``m`` cannot lead (None: it can)."""
        if not m.alive:
            return "its agent is gone (liveliness or bus state)"
        if m.status in FINAL_STATUSES:
            return m.status
        since = self.down_since.get(m.id)
        if since is not None and t_s - since >= self.timeout_s:
            return f"{m.status} for {self.timeout_s:g} s"
        return None

    def _able(self, m, t_s: float) -> bool:
        return m.alive and m.status == ROW and self._failed(m, t_s) is None

    # ------------------------------------------------------------ one tick
    def update(self, t_s: float, members: list, references=(), heading_rad: Optional[float] = None,
               slot_offsets: Optional[np.ndarray] = None, claims=()) -> list:
        """This tick's view: ``members`` (usvlink.tick.FleetMember: id, own, status, alive, xy) in config
        order, the ``references`` heard on the bus, the planned formation ``heading_rad``, the
        formation's ``slot_offsets`` (for re-slotting) and the peers' ``claims``: (leader id, term) as
        each live peer's agent sees it (its bus state), so that an agent never leads an older term
        than one a peer knows. Returns the events."""
        events: list = []
        if self.started_s is None:
            self.started_s = t_s
        by_id = {m.id: m for m in members}
        for m in members:
            if m.status == ROW and m.alive:
                self.down_since.pop(m.id, None)
                self.seen.add(m.id)
            else:
                self.down_since.setdefault(m.id, t_s)
        alive = sum(1 for m in members if m.own or m.alive)
        had_quorum, self.quorum = self.quorum, 2 * alive > len(self.order)
        events += self._hear(t_s, by_id, references)
        events += self._learn(claims)
        leader = by_id[self.leader_id]
        why = self._failed(leader, t_s)
        if self.term == 1 and self.leader_id not in self.seen and t_s - self.started_s < self.startup_grace_s:
            why = None  # the first leader, not heard of yet: its agent may still be starting up
        if why is not None:
            if not self.deposed:
                events.append(f"leader {leader.id} (term {self.term}) failed: {why}")
            self.deposed = True  # back or not, it does not lead this term again: a successor's term comes
            successor = self._successor(t_s, by_id)
            if successor is not None and successor.own and self.quorum:
                events += self._take_lead(successor, why, by_id, t_s, heading_rad, slot_offsets)
                leader = successor
        if self.quorum and not had_quorum and self.listen_first:
            self.listen_until = t_s + self.timeout_s  # (back) among a majority: hear its term before leading
        was_leading = self.leading
        may_lead = leader.own and self.quorum and not self.deposed and self._able(leader, t_s) \
            and t_s >= self.listen_until
        self.leading = may_lead
        if was_leading and not self.leading and leader.own and not self.quorum:
            events.append(f"{leader.id} stops leading: {alive} of {len(self.order)} vessels alive, "
                          f"fewer than a majority; holding station")
        if had_quorum and not self.quorum and not leader.own:
            events.append(f"{alive} of {len(self.order)} vessels alive, fewer than a majority: holding station")
        if self.leading:
            events += self._slot_returning(by_id, leader, t_s, heading_rad, slot_offsets)
        return events

    def _hear(self, t_s: float, by_id: dict, references) -> list:
        """The references: the best of a live leader wins over ours if its term is later, or the same
        term and its leader earlier in succession; ours is refreshed from the current leader's."""
        best = None
        for r in references:
            m = by_id.get(r.leader_id)
            if m is None or r.term < 1:
                continue
            if r.term < self.term:
                self.stale_references += 1
                continue
            if not m.alive or self._failed(m, t_s) is not None:
                continue  # a leader we see gone or failed is not followed
            if best is None or (r.term, -self.rank[r.leader_id], r.seq) > (best.term, -self.rank[best.leader_id],
                                                                               best.seq):
                best = r
        if best is None:
            return []
        events = []
        later = best.term > self.term
        earlier_same_term = best.term == self.term and self.rank[best.leader_id] < self.rank[self.leader_id]
        # not leading (listening, or cut off until now), we take the term's leader that leads, not compete
        deferring = best.term == self.term and best.leader_id != self.leader_id and not self.leading
        if later or earlier_same_term or deferring:
            old = self.leader_id
            stepped_down = by_id[old].own and self.leading
            self.leader_id, self.term = best.leader_id, best.term
            self.changes += int(old != best.leader_id)
            why = ("its reference has a later term" if later
                   else f"two leaders in term {best.term}: {best.leader_id} comes first in succession"
                   if earlier_same_term else f"it leads term {best.term}")
            events.append(f"leader {best.leader_id} (term {best.term}): {why}"
                          + (f"; {old} steps down" if stepped_down else ""))
            self.leading = False
            self.deposed = False
        if best.leader_id == self.leader_id and best.term == self.term and not by_id[best.leader_id].own:
            if self.reference is None or (self.reference.term, self.reference.leader_id) != (best.term, best.leader_id) \
                    or best.seq >= self.reference.seq:
                self.reference = best
                if best.slots:
                    self.slots = {vid: s for vid, s in best.slots.items() if vid in self.rank}
        return events

    def _learn(self, claims) -> list:
        """A later term a peer knows of (its leader's reference maybe not heard by us, or not sent: the
        leader may be failing) is ours from now: we follow it, or fail it over to term + 1, never lead
        an older one."""
        best = max(((t, -self.rank[vid], vid) for vid, t in claims if vid in self.rank and t > self.term),
                   default=None)
        if best is None:
            return []
        term, _, vid = best
        stepped_down = self.leading
        self.leader_id, self.term = vid, term
        self.leading = self.deposed = False
        self.reference = None
        return [f"leader {vid} (term {term}): a peer knows this later term" + ("; we step down" if stepped_down else "")]

    def _successor(self, t_s: float, by_id: dict):
        """The next steerable, alive vessel after the leader in succession (cyclically), or None."""
        k = self.rank[self.leader_id]
        for step in range(1, len(self.order)):
            m = by_id[self.order[(k + step) % len(self.order)]]
            if self._able(m, t_s):
                return m
        return None

    def _take_lead(self, new, why: str, by_id: dict, t_s: float, heading_rad, slot_offsets) -> list:
        old = self.leader_id
        self.leader_id, self.term = new.id, self.term + 1
        self.changes += 1
        self.deposed = False
        self.reference = None
        followers = [m for m in by_id.values() if m is not new and self._able(m, t_s)]
        self.slots, travel = reslot(new, followers, heading_rad, slot_offsets)
        table = ", ".join(f"{vid} {s}" for vid, s in sorted(self.slots.items(), key=lambda kv: kv[1]))
        return [f"{new.id} leads (term {self.term}) after {old}: {why}; followers re-slotted "
                f"({table}; {travel:.1f} m in all)"]

    def _slot_returning(self, by_id: dict, leader, t_s: float, heading_rad, slot_offsets) -> list:
        """Every steerable vessel without a slot (one back) gets the free slot nearest to it."""
        if slot_offsets is None or leader.xy is None:
            return []
        events = []
        free = sorted(set(range(len(slot_offsets))) - set(self.slots.values()))
        points = world_slots(np.asarray(leader.xy, float), heading_rad if heading_rad is not None else leader.heading,
                             np.asarray(slot_offsets, float).reshape(-1, 2))
        self.slots.pop(leader.id, None)
        for m in by_id.values():
            if m is leader or m.id in self.slots or not free or m.xy is None or not self._able(m, t_s):
                continue
            s = min(free, key=lambda j: math.dist(m.xy, points[j]))
            free.remove(s)
            self.slots[m.id] = s
            events.append(f"{m.id} joins as a follower in slot {s}")
        return events

    def slot_of(self, vessel_id: str) -> Optional[int]:
        return self.slots.get(vessel_id)


def reslot(leader, followers: list, heading_rad: Optional[float], slot_offsets) -> tuple:
    """The followers' slots round ``leader`` (where it is, at the planned heading) with the least total
    travel: ({id: slot}, metres in all). Followers without a position keep no slot."""
    placed = [m for m in followers if m.xy is not None]
    if slot_offsets is None or leader.xy is None or not placed:
        return {}, 0.0
    offsets = np.asarray(slot_offsets, float).reshape(-1, 2)
    points = world_slots(np.asarray(leader.xy, float), heading_rad if heading_rad is not None else leader.heading,
                         offsets)
    placed = placed[:len(points)]
    cost = [[math.dist(m.xy, p) for p in points] for m in placed]
    cols = min_cost_assignment(cost)
    return {m.id: c for m, c in zip(placed, cols)}, sum(cost[i][c] for i, c in enumerate(cols))
