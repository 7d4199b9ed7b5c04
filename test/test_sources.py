"""SourceGuard: one sender from several, by publication sequence numbers alone."""

from __future__ import annotations

from par4_msgs_py.sources import SourceGuard

T = 0.005


def feed(guard: SourceGuard, msgs: list[tuple[int, float]]) -> list[bool]:
    return [guard.admit(seq, t) for seq, t in msgs]


def test_one_sender_is_admitted_even_with_gaps():
    g = SourceGuard()
    seqs = [1, 2, 3, 5, 9, 10, 11]  # a depth-1 reader may skip numbers
    assert all(feed(g, [(s, k * T) for k, s in enumerate(seqs)]))
    assert g.conflicts == 0 and g.active_senders(len(seqs) * T) == 1


def test_a_second_sender_is_refused_at_once_and_for_the_hold():
    g = SourceGuard(hold=1.0)
    ok = feed(g, [(500 + k, k * T) for k in range(100)])
    assert all(ok)
    t = 100 * T
    # The intruder starts its own counter at 1 and both send at 200 Hz.
    mixed = []
    for k in range(20):
        mixed += [(600 + k, t + k * T), (1 + k, t + k * T + 0.001)]
    verdict = feed(g, mixed)
    assert verdict[0] and not any(verdict[1:])  # from the intruder's first message on, nothing
    assert g.active_senders(t + 20 * T) == 2
    # The intruder stops; the genuine stream is refused until `hold` after the last evidence ...
    t2 = t + 20 * T
    assert not g.admit(620, t2 + 0.5)
    # ... and admitted again after it.
    assert g.admit(621, t2 + 1.2)


def test_an_intruder_with_a_larger_counter_is_caught_too():
    g = SourceGuard()
    feed(g, [(1 + k, k * T) for k in range(50)])
    t = 50 * T
    verdict = feed(g, [(9000, t), (51, t + 0.001), (9001, t + T)])
    assert verdict[0] is True or verdict[1] is False  # at most its first message gets through
    assert not verdict[1] and not verdict[2]


def test_a_restarted_publisher_is_obeyed_without_a_conflict():
    g = SourceGuard(grace=0.1)
    feed(g, [(1 + k, k * T) for k in range(400)])  # old controller, then it dies
    t = 400 * T + 2.0  # a new one starts two seconds later, counting from 1 again
    assert all(feed(g, [(1 + k, t + k * T) for k in range(50)]))
    assert g.conflicts == 0


def test_a_resumed_old_sender_beside_a_new_one_is_a_conflict():
    g = SourceGuard(grace=0.1, hold=1.0)
    feed(g, [(1 + k, k * T) for k in range(400)])  # A, then SIGSTOPped
    t = 400 * T + 3.0
    feed(g, [(1 + k, t + k * T) for k in range(100)])  # B takes over
    t += 100 * T
    verdict = feed(g, [(401, t), (101, t + 0.001), (402, t + T), (102, t + T + 0.001)])  # A resumes
    assert not verdict[1] and not verdict[2] and not verdict[3]
    assert g.conflicts >= 1


def test_a_conflict_is_rearmed_while_the_graph_still_lists_two_publishers():
    """A spoofer sending right after every genuine sample can starve the genuine one at a depth-1
    reader: the numbers then look like one stream. After evidence, the node rearms the hold as it
    expires while two publishers are matched (controller_node.on_state)."""
    g = SourceGuard(grace=0.1, hold=1.0)
    for k in range(1, 50):
        assert g.admit(k, k * 0.005)
    assert not g.admit(1, 0.25)  # a second counter while the first sends: evidence
    t = 0.25
    for s in range(2, 400):  # only the intruder is heard from now on
        t += 0.005
        if g.expiring(t):
            g.rearm(t)  # the graph still lists two publishers
        assert not g.admit(s, t), (s, t)
    assert not g.expiring(t) and g.in_conflict(t)
    t = g.conflict_until + 0.001  # the graph lists one publisher again: nothing rearms
    assert g.expiring(t) and g.admit(400, t)


class Graph:
    """The graph's publisher count as the node's callback gives it, with a log of every query."""

    def __init__(self, count: int) -> None:
        self.count, self.asked = count, 0

    def __call__(self) -> int:
        self.asked += 1
        return self.count


def test_a_takeover_after_the_readers_own_stall_is_refused_while_two_publishers_are_listed():
    """The reader stalls past the grace; the spoofer sends right after every genuine sample, so a
    depth-1 reader only ever holds the spoofer's from then on. By the numbers that is a restart;
    with two publishers in the graph it is refused, for as long as both are there."""
    for start in (1, 5000):  # the spoofer's counter below or above the genuine one's
        g, graph = SourceGuard(grace=0.1, hold=1.0), Graph(2)
        assert all(g.admit(k, k * T, graph) for k in range(1, 200))
        t = 200 * T + 0.3  # the reader wakes 0.3 s later
        verdicts = [g.admit(start + k, t + k * T, graph) for k in range(600)]
        assert not any(verdicts), start  # three seconds, three holds: refused throughout
        assert g.conflicts >= 1
        graph.count = 1  # the spoofer is gone from the graph: its stream is the only one now
        t += 600 * T + 1.0
        assert g.admit(start + 600, t, graph)


def test_a_restart_after_a_gap_is_obeyed_when_the_graph_lists_one_publisher():
    g, graph = SourceGuard(grace=0.1, hold=1.0), Graph(1)
    assert all(g.admit(k, k * T, graph) for k in range(1, 200))
    t = 200 * T + 2.0
    assert all(g.admit(k, t + k * T, graph) for k in range(1, 100))
    assert g.conflicts == 0 and graph.asked == 1  # at the new counter only


def test_a_silent_second_publisher_takes_nothing_from_the_stream_that_sends_gaps_or_not():
    g, graph = SourceGuard(grace=0.1, hold=1.0), Graph(2)  # a publisher that exists and never sends
    assert all(g.admit(k, k * T, graph) for k in range(1, 2000))
    t = 2000 * T
    for stall in (0.3, 2.5):  # the reader stalls; the one sender went on at its rate meanwhile
        t += stall
        k = round(t / T)
        assert all(g.admit(k + j, t + j * T, graph) for j in range(100))
        t += 100 * T
    assert graph.asked == 0 and g.conflicts == 0


class _GeneralGuard(SourceGuard):
    """Every message through the general algorithm: the reference the fast path must equal."""

    _FAST_PATH = False


def test_the_one_stream_fast_path_decides_as_the_general_case():
    """Random traffic (one sender with skips and stalls, restarts, intruders, a graph that lists
    one or two publishers): every verdict and the guard's counts equal the general algorithm's."""
    import random

    rng = random.Random(7)
    for trial in range(300):
        fast, ref = SourceGuard(grace=0.1, hold=0.5), _GeneralGuard(grace=0.1, hold=0.5)
        listed = rng.choice([1, 2])
        seqs, t = [rng.randrange(1, 1000)], 0.0
        for _ in range(rng.randrange(50, 400)):
            r = rng.random()
            t += rng.choice([T, T, T, 0.0005, 0.3]) if r > 0.02 else 1.0
            if r < 0.03:
                seqs.append(rng.randrange(1, 1000))  # a restart or an intruder's counter
            k = rng.randrange(len(seqs))
            seqs[k] += 1 if rng.random() < 0.9 else rng.randrange(2, 20)
            seq = seqs[k] if rng.random() > 0.01 else None
            pubs = (lambda n=listed: n) if trial % 2 else None
            assert fast.admit(seq, t, pubs) == ref.admit(seq, t, pubs), (trial, seq, t)
            assert (fast.conflicts, fast.refused, fast.conflict_until, fast.active_senders(t)) == \
                (ref.conflicts, ref.refused, ref.conflict_until, ref.active_senders(t))
