"""The e-stop's channel and the server's heartbeat, as a robot process polls them."""

import multiprocessing as mp
import threading
import time

from server.channel import Channel, Heart, RobotSide


class Arms:
    """Just what the watchdog needs of an ArmGroup: the arms, and a halt of each."""

    arms = ("left", "right")

    def __init__(self) -> None:
        self.halted: list[str] = []

    def halt_arm(self, arm: str) -> None:
        self.halted.append(arm)


def test_the_stop_flag_crosses_to_another_process_view_at_once():
    ch = Channel(mp.get_context("spawn"), watchdog_s=0)
    side = RobotSide(ch)
    assert not side.is_set()
    ch.set()
    assert side.is_set()


def test_the_watchdog_halts_the_arms_without_heartbeats_and_holds_until_the_server_beats_again():
    ch = Channel(mp.get_context("spawn"), watchdog_s=0.1)
    trips: list[float] = []
    side = RobotSide(ch, on_trip=trips.append)
    arms = Arms()
    side.bind(arms)
    ch.beat()
    assert not side.is_set() and arms.halted == []  # a fresh beat: nothing happens
    time.sleep(0.15)  # no server beats: more than 100 ms without one

    def come_back() -> None:
        time.sleep(0.2)
        ch.beat()

    threading.Thread(target=come_back).start()
    t0 = time.monotonic()
    assert not side.is_set()  # held there until the beat came back, then goes on (no stop)
    held = time.monotonic() - t0
    assert arms.halted == ["left", "right"] and len(trips) == 1 and trips[0] > 0.1
    assert 0.15 <= held < 2.0 and side.trips == 1


def test_a_stop_during_the_hold_ends_it_and_a_dead_parent_is_a_stop():
    ch = Channel(mp.get_context("spawn"), watchdog_s=0.05)
    time.sleep(0.08)
    threading.Timer(0.1, ch.set).start()
    assert RobotSide(ch).is_set()  # held, then stopped: the trial ends
    ch2 = Channel(mp.get_context("spawn"), watchdog_s=0.05)
    time.sleep(0.08)
    assert RobotSide(ch2, parent_alive=lambda: False).is_set()


def test_the_heart_beats_every_channel_it_holds():
    heart = Heart()
    ch = Channel(mp.get_context("spawn"), watchdog_s=0.1)
    heart.add(ch)
    try:
        time.sleep(0.3)
        assert not RobotSide(ch).is_set()  # beaten meanwhile: no hold
        assert time.monotonic() - ch.mem[1] < 0.1
    finally:
        heart.close()


def test_a_hold_halts_one_arm_at_the_next_poll_and_only_once():
    ch = Channel(mp.get_context("spawn"), watchdog_s=0)
    side, arms = RobotSide(ch), Arms()
    side.bind(arms)
    ch.hold("right")
    assert not side.is_set() and arms.halted == ["right"]  # held, not stopped
    assert not side.is_set() and arms.halted == ["right"]


def test_a_manual_arm_whose_driver_goes_quiet_holds_and_loses_its_target(tmp_path):
    import queue

    import numpy as np

    from autonomy.ports import ArmMode
    from server.db import open_db
    from server.supervision import ServerSideSupervisor
    from server.worker import TrialWorker

    engine, factory = open_db(tmp_path / "d.sqlite")
    worker = TrialWorker(factory, tmp_path / "d.sqlite", None, say=lambda m: None, deadman_s=0.3)
    modes: queue.Queue = queue.Queue()
    sup = ServerSideSupervisor(queue.Queue(), queue.Queue(), modes)
    ch = Channel(mp.get_context("spawn"), watchdog_s=0)
    worker.supervisor, worker._channel = sup, ch  # as while a trial runs
    try:
        sup.set_mode("left", ArmMode("manual", np.eye(4), False, "operator", None))
        for _ in range(10):  # the person keeps speaking: it goes on
            time.sleep(0.1)
            sup.keep_alive("left")
        assert ch.mem[3] == 0 and sup.arm_mode("left").target is not None
        time.sleep(0.6)  # quiet for longer than 0.3 s
        assert ch.mem[3] == 1 and sup.arm_mode("left").target is None
        assert sup.arm_mode("left").mode == "manual" and sup.arm_mode("left").by == "deadman"
        assert ch.mem[4] == 0  # the other arm is left alone
    finally:
        sup.close()
        worker.heart.close()
        engine.dispose()
