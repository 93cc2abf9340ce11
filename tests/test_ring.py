"""Tests of the token ring (coordinator/ring.py) as a pure state machine: no Zenoh, time passed in."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.ring import SendToken, TickComplete, TickRecord, TokenRing

ORDER = ("cam1", "cam2", "cam3")
B = 0.1  # budget, s


def ring(members=ORDER, order=ORDER, budget=B) -> TokenRing:
    return TokenRing(order, budget, members=members)


def done(r: TokenRing, now: float, ok: bool = True):
    return r.on_done(r.holder, r.tick, r.seq, now, ok=ok)


def test_a_tick_passes_the_token_in_order_and_completes():
    r = ring()
    a = r.start_tick(0, now=10.0)
    assert a == SendToken(tick=0, holder="cam1", seq=1, deadline=10.0 + B, budget_s=B, chain=("cam2", "cam3"))
    assert r.busy and r.holder == "cam1" and r.deadline == pytest.approx(10.1)
    # the agents hand the token on along the chain: the ring only records it (nothing to send)
    assert done(r, 10.01) == SendToken(tick=0, holder="cam2", seq=2, deadline=10.01 + B, budget_s=B,
                                       chain=("cam3",), relayed=True)
    a = done(r, 10.02)
    assert a.holder == "cam3" and a.relayed and a.chain == ()
    end = done(r, 10.03)
    assert isinstance(end, TickComplete)
    assert end.record == TickRecord(tick=0, started=10.0, ended=10.03, planned=ORDER)
    assert end.record.round_s == pytest.approx(0.03)
    assert not r.busy and r.holder is None and r.deadline is None and r.tick is None
    assert r.ticks_completed == 1 and r.missed_deadlines == 0
    # the next tick starts from the first again, seq keeps growing
    assert r.start_tick(1, 11.0) == SendToken(tick=1, holder="cam1", seq=4, deadline=11.0 + B, budget_s=B,
                                              chain=("cam2", "cam3"))
    assert r.counters()["relayed"] == 2


def test_the_shot_order_decides_not_the_join_order():
    r = ring(members=())
    for name in ("cam3", "cam1", "cam2"):
        r.on_join(name, 0.0)
    assert r.members == ORDER
    assert r.start_tick(0, 0.0).holder == "cam1"


def test_absent_members_are_skipped_and_recorded():
    r = ring(members=("cam1", "cam3"))
    assert r.start_tick(0, 0.0).holder == "cam1"
    assert done(r, 0.01).holder == "cam3"
    rec = done(r, 0.02).record
    assert rec.planned == ("cam1", "cam3") and rec.absent == ("cam2",)


def test_no_members_completes_the_tick_at_once():
    r = ring(members=())
    end = r.start_tick(0, 5.0)
    assert isinstance(end, TickComplete) and end.record.absent == ORDER and end.record.round_s == 0


def test_a_missed_deadline_skips_the_holder():
    r = ring()
    r.start_tick(0, 0.0)
    assert r.on_timeout(0.05) is None  # too early: nothing happens
    assert r.holder == "cam1"
    a = r.on_timeout(0.1)
    # the chain is broken: an explicit token with a fresh chain, and the seq cam2 expected anyway
    assert a.holder == "cam2" and a.deadline == pytest.approx(0.2)
    assert not a.relayed and a.chain == ("cam3",) and a.seq == 2
    assert r.holder_timeouts == 1 and r.missed_deadlines == 1
    # the late holder's done is now stale
    assert r.on_done("cam1", 0, 1, 0.11) is None and r.stale_dones == 1
    done(r, 0.12)
    rec = done(r, 0.13).record
    assert rec.planned == ("cam2", "cam3") and rec.missed == ("cam1",) and rec.skipped == ("cam1",)
    assert "cam1" in r.members  # missing a deadline is not leaving


def test_a_done_after_the_deadline_but_before_the_timeout_is_taken():
    r = ring(members=("cam1",))
    r.start_tick(0, 0.0)
    end = done(r, 0.5)
    assert isinstance(end, TickComplete) and end.record.planned == ("cam1",)
    assert r.late_dones == 1 and r.holder_timeouts == 0


def test_a_failed_solve_is_recorded_and_the_ring_moves_on():
    r = ring(members=("cam1", "cam2"))
    r.start_tick(0, 0.0)
    assert done(r, 0.01, ok=False).holder == "cam2"
    rec = done(r, 0.02).record
    assert rec.failed == ("cam1",) and rec.planned == ("cam2",)


def test_the_holder_leaving_passes_the_token_on():
    r = ring()
    r.start_tick(0, 0.0)
    a = r.on_leave("cam1", 0.01)
    assert a.holder == "cam2" and a.seq == 2
    assert r.members == ("cam2", "cam3")
    done(r, 0.02)
    rec = done(r, 0.03).record
    assert rec.left == ("cam1",) and rec.planned == ("cam2", "cam3")


def test_a_member_leaving_before_its_turn_is_skipped_and_one_that_planned_stays_planned():
    r = ring()
    r.start_tick(0, 0.0)
    assert r.on_leave("cam3", 0.001) is None
    a = done(r, 0.01)
    assert a.holder == "cam2" and a.relayed and a.chain == ()  # cam2 still follows cam1
    assert r.on_leave("cam1", 0.011) is None  # already planned this tick
    rec = done(r, 0.02).record
    assert rec.planned == ("cam1", "cam2") and rec.left == ("cam3",)


def test_the_last_holder_leaving_completes_the_tick():
    r = ring(members=("cam1",))
    r.start_tick(0, 0.0)
    end = r.on_leave("cam1", 0.01)
    assert isinstance(end, TickComplete) and end.record.left == ("cam1",)


def test_a_member_gone_before_its_turn_breaks_the_chain_so_the_next_gets_an_explicit_token():
    r = ring()
    assert r.start_tick(0, 0.0).chain == ("cam2", "cam3")
    r.on_leave("cam2", 0.001)  # cam3 would wait for cam2's done, which never comes
    a = done(r, 0.01)
    assert a.holder == "cam3" and not a.relayed and a.seq == 2 and a.chain == ()


def test_relayed_hand_overs_follow_only_the_chain_last_sent():
    order = ("a", "b", "c", "d")
    r = TokenRing(order, B, members=order)
    r.start_tick(0, 0.0)
    r.on_timeout(0.2)  # a skipped: explicit token to b, chain (c, d)
    a = done(r, 0.21)
    assert a.holder == "c" and a.relayed
    r.on_leave("d", 0.22)
    end = done(r, 0.23)
    assert isinstance(end, TickComplete) and end.record.missed == ("a",) and end.record.left == ("d",)
    assert r.relayed == 1


def test_shared_deadlines_let_a_holder_use_what_the_ones_before_it_left():
    r = TokenRing(ORDER, B, members=ORDER, shared=True)
    assert r.start_tick(0, 10.0).deadline == pytest.approx(10.0 + B)
    a = done(r, 10.02)           # cam1 was quick: cam2 may plan until two budgets after the start
    assert a.deadline == pytest.approx(10.0 + 2 * B) and a.budget_s == pytest.approx(2 * B - 0.02)
    a = done(r, 10.29)           # cam2 was slow: cam3 still gets half a budget
    assert a.deadline == pytest.approx(10.29 + B / 2)
    assert r.on_timeout(10.29 + B / 2 - 1e-6) is None
    assert isinstance(r.on_timeout(10.29 + B / 2), TickComplete) and r.holder_timeouts == 1


def test_a_rejoining_member_takes_part_from_the_next_tick():
    r = ring()
    r.start_tick(0, 0.0)
    r.on_leave("cam2", 0.001)
    assert r.on_join("cam2", 0.002) is None  # back already, but not in this tick
    assert done(r, 0.01).holder == "cam3"
    rec = done(r, 0.02).record
    assert rec.left == ("cam2",) and rec.planned == ("cam1", "cam3")
    holders = [r.start_tick(1, 1.0).holder]
    while r.busy:
        a = done(r, 1.01)
        if isinstance(a, SendToken):
            holders.append(a.holder)
    assert holders == list(ORDER)


def test_a_newcomer_joining_mid_tick_waits_for_the_next_tick():
    r = ring(members=("cam1", "cam2"))
    r.start_tick(0, 0.0)
    r.on_join("cam3", 0.001)
    done(r, 0.01)
    rec = done(r, 0.02).record
    assert rec.absent == ("cam3",)
    assert r.start_tick(1, 1.0).holder == "cam1" and r.members == ORDER


def test_names_outside_the_order_are_ignored():
    r = ring()
    assert r.on_join("intruder", 0.0) is None
    assert r.ignored_joins == 1 and "intruder" not in r.members
    r.start_tick(0, 0.0)
    assert r.on_leave("intruder", 0.0) is None
    assert r.on_done("intruder", 0, r.seq, 0.0) is None and r.stale_dones == 1


def test_stale_and_duplicate_dones_are_ignored_and_counted():
    r = ring()
    assert r.on_done("cam1", 0, 1, 0.0) is None  # no tick running
    r.start_tick(5, 0.0)
    seq = r.seq
    assert r.on_done("cam1", 4, seq, 0.01) is None       # wrong tick
    assert r.on_done("cam1", 5, seq + 7, 0.01) is None   # wrong seq
    assert r.on_done("cam2", 5, seq, 0.01) is None       # not the holder
    assert r.holder == "cam1" and r.stale_dones == 4
    assert r.on_done("cam1", 5, seq, 0.02).holder == "cam2"
    assert r.on_done("cam1", 5, seq, 0.03) is None       # duplicate
    assert r.stale_dones == 5 and r.holder == "cam2"


def test_a_tick_started_while_one_runs_is_a_late_round():
    r = ring()
    r.start_tick(0, 0.0)
    assert r.start_tick(1, 0.05) is None
    assert r.late_rounds == 1 and r.missed_deadlines == 1 and r.tick == 0 and r.holder == "cam1"
    done(r, 0.06), done(r, 0.07)
    assert isinstance(done(r, 0.08), TickComplete)
    assert r.start_tick(2, 0.1).tick == 2  # not queued: tick 1 never runs
    assert r.counters()["late_rounds"] == 1


def test_ticks_must_increase():
    r = ring(members=())
    r.start_tick(3, 0.0)
    with pytest.raises(ValueError, match="does not follow"):
        r.start_tick(3, 1.0)


def test_seq_start_sets_the_first_seq():
    r = TokenRing(ORDER, B, members=ORDER, seq_start=1000)
    assert r.start_tick(0, 0.0).seq == 1001


@pytest.mark.parametrize("order, budget, match", [
    (("a", "a"), 0.1, "duplicate"), (("a",), 0.0, "budget_s"), (("a",), float("nan"), "budget_s"),
    (("a",), float("inf"), "budget_s"),
])
def test_bad_construction(order, budget, match):
    with pytest.raises(ValueError, match=match):
        TokenRing(order, budget)


# --------------------------------------------------------------------------- generated event sequences
NAMES = ("a", "b", "c", "d")
SHOT_ORDER = ("c", "a", "d")  # "b" is not in the shot

events = st.lists(st.one_of(
    st.tuples(st.just("join"), st.sampled_from(NAMES)),
    st.tuples(st.just("leave"), st.sampled_from(NAMES)),
    st.tuples(st.just("done"), st.booleans()),                       # the holder's matching done (ok?)
    st.tuples(st.just("stale"), st.sampled_from(("tick", "seq", "holder", "dup"))),
    st.tuples(st.just("wait"), st.floats(0.0, 0.3)),                 # time passes, then the timer fires
    st.tuples(st.just("start"), st.none()),
), max_size=80)


class Checker:
    """Drives a ring and checks its invariants after every event."""

    def __init__(self, initial: set[str]) -> None:
        self.ring = TokenRing(SHOT_ORDER, 0.1, members=initial)
        self.now = 0.0
        self.next_tick = 0
        self.tick_holders: list[str] = []
        self.live_at_start: tuple[str, ...] = ()
        self.live = {n for n in initial}
        self.last_seq = 0
        self.expected_stale = 0
        self.last_done: tuple[str, int, int] | None = None
        self.completed = 0
        self.successor: dict[str, str] = {}  # from the newest explicit token's chain
        self.done_by: str | None = None      # whose matching done produced this action

    def apply(self, action) -> None:
        r = self.ring
        if isinstance(action, SendToken):
            if action.relayed:
                assert self.done_by is not None and self.successor.get(self.done_by) == action.holder, \
                    "relayed to a holder the agents do not know as the successor"
            else:
                self.successor = dict(zip((action.holder, *action.chain), action.chain))
            # the chain is the rest of this tick's holders, in order
            assert all(SHOT_ORDER.index(n) > SHOT_ORDER.index(action.holder) for n in action.chain)
            assert list(action.chain) == sorted(action.chain, key=SHOT_ORDER.index)
            assert action.seq > self.last_seq
            self.last_seq = action.seq
            assert action.holder in self.live, "token sent to a member that is not live"
            assert action.holder in self.live_at_start, "token sent to a member that joined mid-tick"
            assert action.holder not in self.tick_holders, "a member got the token twice in one tick"
            if self.tick_holders:  # order respected
                assert SHOT_ORDER.index(action.holder) > SHOT_ORDER.index(self.tick_holders[-1])
            self.tick_holders.append(action.holder)
            assert r.holder == action.holder and r.busy and action.deadline == pytest.approx(self.now + 0.1)
        elif isinstance(action, TickComplete):
            rec = action.record
            outcomes = rec.planned + rec.failed + rec.missed + rec.left + rec.absent
            assert sorted(outcomes) == sorted(SHOT_ORDER), "every name in the order is in exactly one outcome"
            assert set(rec.planned + rec.failed + rec.missed + rec.left) <= set(self.live_at_start)
            assert set(rec.absent) == set(SHOT_ORDER) - set(self.live_at_start)
            assert set(rec.planned + rec.failed + rec.missed) <= set(self.tick_holders)
            assert not r.busy and r.holder is None
            self.completed += 1
        else:
            assert action is None
        # at most one holder, and only while a tick runs
        assert r.busy == (r.holder is not None)
        if r.busy:
            assert r.holder is not None and r.holder == self.tick_holders[-1]
        assert r.stale_dones == self.expected_stale

    def step(self, event) -> None:
        r = self.ring
        kind, arg = event
        if kind == "join":
            self.live.add(arg) if arg in SHOT_ORDER else None
            self.apply(r.on_join(arg, self.now))
        elif kind == "leave":
            self.live.discard(arg)
            self.apply(r.on_leave(arg, self.now))
        elif kind == "done":
            if r.busy:
                self.last_done = (r.holder, r.tick, r.seq)
                self.done_by = r.holder
                self.apply(r.on_done(r.holder, r.tick, r.seq, self.now, ok=arg))
                self.done_by = None
            else:
                self.expected_stale += 1
                self.apply(r.on_done("a", 0, r.seq, self.now))
        elif kind == "stale":
            if r.busy:
                holder, tick, seq = r.holder, r.tick, r.seq
                if arg == "tick":
                    tick -= 1
                elif arg == "seq":
                    seq += 1
                elif arg == "holder":
                    holder = next(n for n in NAMES if n != holder)
                elif self.last_done is not None:  # a repeat of the last accepted done
                    holder, tick, seq = self.last_done
                else:
                    seq -= 1
            else:
                holder, tick, seq = "c", 0, 0
            self.expected_stale += 1
            self.apply(r.on_done(holder, tick, seq, self.now))
        elif kind == "wait":
            self.now += arg
            self.apply(r.on_timeout(self.now))
        elif kind == "start":
            was_busy = r.busy
            late = r.late_rounds
            action = r.start_tick(self.next_tick, self.now)
            if was_busy:
                assert r.late_rounds == late + 1 and action is None
            else:
                self.tick_holders = []
                self.live_at_start = tuple(n for n in SHOT_ORDER if n in self.live)
            self.next_tick += 1
            self.apply(action)

    def finish(self) -> None:
        """Every tick ends: with nobody answering, the deadlines alone end it within len(order) timeouts."""
        for _ in range(len(SHOT_ORDER) + 1):
            if not self.ring.busy:
                break
            self.now += 0.1
            self.apply(self.ring.on_timeout(self.now))
        assert not self.ring.busy


@settings(max_examples=400, deadline=None)
@given(st.sets(st.sampled_from(NAMES)), events)
def test_generated_event_sequences_keep_the_invariants(initial, evs):
    c = Checker(set(initial))
    c.live &= set(SHOT_ORDER)
    for ev in evs:
        c.step(ev)
    c.finish()
    r = c.ring
    assert r.members == tuple(n for n in SHOT_ORDER if n in c.live)
    assert r.ticks_completed == c.completed
    assert r.missed_deadlines == r.holder_timeouts + r.late_rounds


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sets(st.sampled_from(SHOT_ORDER)), min_size=1, max_size=20))
def test_lockstep_with_prompt_agents_every_live_member_plans_once_per_tick(lives):
    """Agents that always answer: each tick, exactly the members live at its start plan, in order."""
    r = TokenRing(SHOT_ORDER, 0.1)
    now = 0.0
    for tick, live in enumerate(lives):
        for n in SHOT_ORDER:
            (r.on_join if n in live else r.on_leave)(n, now)
        holders = []
        a = r.start_tick(tick, now)
        while isinstance(a, SendToken):
            holders.append(a.holder)
            now += 0.01
            a = r.on_done(a.holder, a.tick, a.seq, now)
        assert isinstance(a, TickComplete)
        assert tuple(holders) == a.record.planned == tuple(n for n in SHOT_ORDER if n in live)
    assert r.missed_deadlines == 0 and r.stale_dones == 0


def test_the_coordinator_drops_a_hand_back_that_came_on_another_holders_key():
    """Each holder hands back on its own key; one naming another holder than its key is dropped and counted (the
    router's check on the key is then the check on the sender), one on its own key reaches the ring."""
    from coordinator.service import Coordinator, CoordinatorConfig
    from protocol.messages import TokenDoneMsg
    from protocol.shot import resolve_shot
    from protocol.zenoh_glue import Stamped, zenoh_config

    shot = resolve_shot("fig4-crossing")
    c = Coordinator(CoordinatorConfig(shot, zenoh_config(mode="peer")))
    first, second = c.order[:2]
    done = TokenDoneMsg(holder=first, tick=0, seq=1)
    assert c._handle_item(Stamped(c.keys.token_done(second), done, 0.0), 0.0) is None
    assert c.misaddressed_done == 1 and c.ring.stale_dones == 0 and c.counters()["misaddressed_done"] == 1
    assert not c._handle_item(Stamped(c.keys.token_done(first), done, 0.0), 0.0)   # no token out: stale
    assert c.misaddressed_done == 1 and c.ring.stale_dones == 1


class _Sent(list):
    """What the coordinator published (its Zenoh publishers' ``put``), kept in order."""

    put = list.append


def test_a_hand_back_queued_before_its_deadline_counts_though_the_coordinator_woke_after_it():
    """On a busy machine the coordinator may wake past a holder's deadline with the holder's hand-back already in its
    inbox, stamped in time: the holder planned (it is not skipped, nor its successor's token re-sent); a hand-back
    stamped after the deadline is a missed deadline as before."""
    import asyncio

    from coordinator.service import Coordinator, CoordinatorConfig
    from protocol.messages import TokenDoneMsg
    from protocol.shot import resolve_shot
    from protocol.zenoh_glue import Stamped, zenoh_config

    shot = resolve_shot("fig7-four-drones")
    c = Coordinator(CoordinatorConfig(shot, zenoh_config(mode="peer"), realtime=True))
    c.pub_token, c.pub_round = _Sent(), _Sent()
    c._phase, c._tick = "ring", 0
    for name in c.order:
        c.ring.on_join(name, 99.0)
    first = c.ring.start_tick(0, 100.0, None)
    first = first[0] if isinstance(first, list) else first
    assert isinstance(first, SendToken) and first.holder == c.order[0]
    inbox: asyncio.Queue = asyncio.Queue()
    on_time = first.deadline - 0.001
    inbox.put_nowait(Stamped(c.keys.token_done(first.holder), TokenDoneMsg(holder=first.holder, tick=0, seq=first.seq),
                             on_time))
    c.take_pending(inbox, first.deadline + 0.004)   # woke 4 ms late
    assert c.ring.holders == (c.order[1],) and c.ring.missed_deadlines == 0 and c.ring.late_dones == 0
    assert c.pub_token == []   # the first holder handed the token on itself: nothing re-sent
    second_seq, second_deadline = c.ring.seq, c.ring.deadline
    inbox.put_nowait(Stamped(c.keys.token_done(c.order[1]), TokenDoneMsg(holder=c.order[1], tick=0, seq=second_seq),
                             second_deadline + 0.001))   # came after its deadline
    c.take_pending(inbox, second_deadline + 0.002)
    assert c.ring.missed_deadlines == 1 and c.ring.stale_dones == 1 and c.ring.holders == (c.order[2],)
    from protocol.messages import TokenMsg, decode

    assert [decode(p, TokenMsg).holder for p in c.pub_token] == [c.order[2]]   # the next one sent its token
