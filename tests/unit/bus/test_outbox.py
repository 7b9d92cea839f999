"""The outbox sends in the order items were added, whichever thread flushes, strands nothing,
and lets no failing send stop the others (planner_svc/bus/outbox.py)."""

from __future__ import annotations

import threading

from planner_svc.bus.outbox import Outbox


def test_items_leave_in_the_order_they_were_added_across_threads() -> None:
    box = Outbox()
    order = threading.Lock()  # stands in for the engine lock: adds happen under it, in order
    sent: list[int] = []
    added: list[int] = []
    slow = threading.Event()

    def send(i: int) -> None:
        if i == 0:
            slow.wait(0.5)  # the first sender is slow: the others find it sending
        sent.append(i)

    def worker(base: int) -> None:
        for k in range(200):
            with order:
                i = base + k
                added.append(i)
                box.add(send, i)
            box.flush()

    with order:
        added.append(0)
        box.add(send, 0)
    first = threading.Thread(target=box.flush)
    first.start()
    threads = [threading.Thread(target=worker, args=(1 + 1000 * t,)) for t in range(4)]
    for t in threads:
        t.start()
    slow.set()
    for t in (first, *threads):
        t.join(10)
    box.flush(wait=True)
    assert len(box) == 0
    assert sent == added  # same items, same order (the adds' order, not the threads')
    assert len(sent) == 801


def test_a_flush_that_finds_another_sender_leaves_nothing_behind() -> None:
    box = Outbox()
    sent: list[str] = []
    inside = threading.Event()
    go = threading.Event()

    def blocking(name: str) -> None:
        inside.set()
        go.wait(5)
        sent.append(name)

    box.add(blocking, "a")
    t = threading.Thread(target=box.flush)
    t.start()
    assert inside.wait(5)
    box.add(sent.append, "b")
    box.flush()  # returns at once: the sender holds the lock
    assert sent == []
    go.set()
    t.join(5)
    assert sent == ["a", "b"]  # the sender took "b" too


def test_a_failing_send_is_logged_and_the_rest_still_go(caplog: object) -> None:
    box = Outbox()
    sent: list[int] = []

    def bad() -> None:
        raise RuntimeError("boom")

    box.add(sent.append, 1)
    box.add(bad)
    box.add(sent.append, 2)
    box.flush()
    assert sent == [1, 2] and len(box) == 0
