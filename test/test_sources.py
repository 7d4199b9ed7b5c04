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
