"""The simulated prototype as a CAN node: it reacts to DBC frames only."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from prototype_io import read_sensors, set_setpoint, set_setpoints

from cdli_hil.drivers.bus import BusOptions, CanPort, open_bus
from firmware_sim.node import FirmwareNodes
from firmware_sim.prototype import LOAD_BLOCK_STEPS, NOISE_BLOCK_SAMPLES, Prototype


@pytest.fixture
def rig(request, config):
    channel = f"fw-test-{request.node.name}"
    nodes = FirmwareNodes(config, CanPort(open_bus(BusOptions(channel=channel), lockstep=True)))
    controller = CanPort(open_bus(BusOptions(channel=channel), lockstep=True))
    _release(nodes)
    yield nodes, controller
    nodes.port.close()
    controller.close()


def _frame(codec, name, values, alive):
    message = codec[name]
    return message.frame_id, message.encode(values, alive)


def _release(nodes):
    """The nodes power up held: release their brakes as a controller's start does."""
    nodes.handle(*_frame(nodes.codec, "BRAKE_CMD", {"BRAKE_CMD_Engage": 0, "BRAKE_CMD_Reason": 0}, 0))


def _cycle(codec, nodes, controller, k, tension=150.0):
    """One lock-step exchange by hand: setpoints for k-1, then SYNC(k); returns
    the decoded feedback of winch L1..L8 and the brake flags."""
    if tension is not None:
        for side in "LR":
            for i in range(1, 9):
                nodes.handle(*_frame(codec, f"SETPOINT_{side}{i}", {f"SETPOINT_{side}{i}_Tension": tension}, k))
    nodes.handle(*_frame(codec, "SYNC", {"SYNC_Cycle": k}, k))
    lengths, brakes = {}, {}
    while (msg := controller.recv(timeout=0.5)) is not None:
        message = codec.by_id(msg.arbitration_id)
        if message.name.startswith("WINCH_L") and message.name.endswith("_FB"):
            values = message.decode(bytes(msg.data))
            lengths[message.name] = values[f"{message.name}_CableLength"]
            brakes[message.name] = values[f"{message.name}_BrakeEngaged"]
        if message.name == "FTS_R_TORQUE":
            break  # the last frame of the answer
    return np.array([lengths[f"WINCH_L{i}_FB"] for i in range(1, 9)]), np.array([brakes[f"WINCH_L{i}_FB"] for i in range(1, 9)])


def _answer(codec, nodes, controller, k, tension=150.0):
    """One lock-step exchange by hand; returns every decoded answer frame by message name."""
    if tension is not None:
        for side in "LR":
            for i in range(1, 9):
                nodes.handle(*_frame(codec, f"SETPOINT_{side}{i}", {f"SETPOINT_{side}{i}_Tension": tension}, k))
    nodes.handle(*_frame(codec, "SYNC", {"SYNC_Cycle": k}, k))
    frames = {}
    while (msg := controller.recv(timeout=0.5)) is not None:
        message = codec.by_id(msg.arbitration_id)
        frames[message.name] = message.decode(bytes(msg.data))
        if message.name == "FTS_R_TORQUE":
            return frames  # the last frame of the answer
    raise AssertionError(f"cycle {k}: the answer stopped after {sorted(frames)}")


def test_a_reading_beyond_its_signal_range_is_saturated_and_flagged(config, codec):
    """An encoder 20 m off: its frame carries the DBC's largest length and the
    winch's fault flag, the winch brakes itself; the nodes go on answering."""
    from firmware_sim.faults import Fault

    channel = "fw-test-out-of-range"
    nodes = FirmwareNodes(config, CanPort(open_bus(BusOptions(channel=channel), lockstep=True)),
                          faults=[Fault("encoder_jump", "WINCH_L3", start_s=0.02, value=20.0)])
    controller = CanPort(open_bus(BusOptions(channel=channel), lockstep=True))
    top = codec["WINCH_L3_FB"].message.get_signal_by_name("WINCH_L3_FB_CableLength").maximum
    try:
        answers = [_answer(codec, nodes, controller, k) for k in range(5)]
    finally:
        nodes.port.close()
        controller.close()
    assert answers[1]["WINCH_L3_FB"]["WINCH_L3_FB_Fault"] == 0
    for fb in (a["WINCH_L3_FB"] for a in answers[2:]):
        assert fb["WINCH_L3_FB_CableLength"] == pytest.approx(top) and fb["WINCH_L3_FB_Fault"] == 1
    assert answers[-1]["WINCH_L3_FB"]["WINCH_L3_FB_BrakeEngaged"] == 1
    assert answers[-1]["WINCH_L4_FB"]["WINCH_L4_FB_Fault"] == 0


def test_a_true_angle_beyond_its_signal_range_is_saturated(rig, codec):
    """The simulator's true pose of a platform turned 2.5 rad (the signal reaches
    2.1 rad) is sent at the signal's limit instead of stopping the nodes."""
    from cdli_hil.kinematics.geometry import rotation_matrix

    nodes, controller = rig
    _answer(codec, nodes, controller, 0)
    nodes.prototype.states.rotation[0] = rotation_matrix(np.array([2.5, 0.0, 0.0]))
    answer = _answer(codec, nodes, controller, 1)
    top = codec["SIM_TRUTH_L_ROT"].message.get_signal_by_name("SIM_TRUTH_L_ROT_Rx").maximum
    assert answer["SIM_TRUTH_L_ROT"]["SIM_TRUTH_L_ROT_Rx"] == pytest.approx(top, abs=1e-5)


def test_encoder_lengths_are_quantised(rig, config, codec):
    nodes, controller = rig
    lengths, _ = _cycle(codec, nodes, controller, 0)
    counts = lengths / config.firmware.encoder_resolution_m
    np.testing.assert_allclose(counts, np.round(counts), atol=0.21)  # DBC resolution is 1 um


def test_brake_command_locks_every_cable(rig, codec):
    """After BRAKE_CMD every winch reports its brake and the platform hangs on the
    locked lengths even with no tension setpoint driving it: the lengths stay put
    (within the stretch of stiff cables); the next test shows the same 20 N
    setpoints without brakes let the platform fall."""
    nodes, controller = rig
    for k in range(3):
        _cycle(codec, nodes, controller, k)
    nodes.handle(*_frame(codec, "BRAKE_CMD", {"BRAKE_CMD_Engage": 1, "BRAKE_CMD_Reason": 1}, 0))
    before, _ = _cycle(codec, nodes, controller, 3, tension=None)
    history = [_cycle(codec, nodes, controller, k, tension=20.0) for k in range(4, 30)]
    assert all(brakes.all() for _, brakes in history)
    # The locked cables only stretch under the platform's weight and the walker's
    # growing load (under a millimetre here; locking with the stretch lost gave 2.4 mm).
    drift = max(np.max(np.abs(lengths - before)) for lengths, _ in history)
    assert drift < 1.5e-3


def test_without_brakes_low_setpoints_let_the_platform_move(rig, codec):
    """The counterpart of the brake test: the same 20 N setpoints without a brake
    command cannot hold 15 kg, so cable lengths change by far more."""
    nodes, controller = rig
    for k in range(3):
        _cycle(codec, nodes, controller, k)
    before, _ = _cycle(codec, nodes, controller, 3, tension=20.0)
    for k in range(4, 30):
        lengths, brakes = _cycle(codec, nodes, controller, k, tension=20.0)
    assert not brakes.any()
    assert np.max(np.abs(lengths - before)) > 5e-3


def test_corrupted_setpoint_is_ignored(rig, codec):
    """The setpoints a period integrates are those a winch holds at its SYNC: the
    last intact one, not a later corrupted one."""
    nodes, _ = rig
    frame_id, data = _frame(codec, "SETPOINT_L1", {"SETPOINT_L1_Tension": 150.0}, 0)
    nodes.handle(frame_id, data)
    frame_id, data = _frame(codec, "SETPOINT_L1", {"SETPOINT_L1_Tension": 1900.0}, 1)
    corrupted = bytes([data[0], data[1], data[2] ^ 0x04, data[3]])
    nodes.handle(frame_id, corrupted)
    nodes.handle(*_frame(codec, "SYNC", {"SYNC_Cycle": 0}, 0))
    assert nodes.prototype.winches.setpoint[0, 0] == pytest.approx(150.0)


def test_winches_brake_when_setpoints_stop_in_lockstep(rig, config, codec):
    """A controller that keeps sending SYNC but no setpoints (hung computation):
    every winch brakes at the first SYNC more than the timeout after the cycle
    its last setpoint belonged to, in simulated time."""
    nodes, controller = rig
    for k in range(3):
        _cycle(codec, nodes, controller, k)  # the last setpoints, sent before SYNC(2), belong to cycle 1
    limit = round(config.firmware.setpoint_timeout_s / config.control.period_s)
    for k in range(3, 2 + limit):
        _, brakes = _cycle(codec, nodes, controller, k, tension=None)
        assert not brakes.any(), k
    _, brakes = _cycle(codec, nodes, controller, 2 + limit, tension=None)
    assert brakes.all()


def test_winches_brake_on_their_own_when_the_controller_dies(config, codec):
    """Real time: after the last setpoint the nodes brake within their timeout
    plus one control period, with no frame from the controller at all."""
    import time

    channel = "fw-test-dead-controller"
    nodes = FirmwareNodes(config, CanPort(open_bus(BusOptions(channel=channel))), lockstep=False)
    controller = CanPort(open_bus(BusOptions(channel=channel)))
    _release(nodes)
    nodes.start()
    try:
        for side in "LR":
            for i in range(1, 9):
                controller.send(*_frame(codec, f"SETPOINT_{side}{i}", {f"SETPOINT_{side}{i}_Tension": 150.0}, 0))
        last = time.monotonic()
        budget = config.firmware.setpoint_timeout_s + config.control.period_s
        while not nodes.prototype.winches.brake.all() and time.monotonic() - last < 10 * budget:
            time.sleep(0.001)
        braked_after = time.monotonic() - last
        assert nodes.prototype.winches.brake.all()
        assert braked_after <= budget + 0.02  # thread wake-up slack on a loaded machine
    finally:
        nodes.stop()
        controller.close()


def test_a_faulty_winch_brakes_itself(config, codec):
    """A winch that raises its fault flag engages its own brake and reports it,
    whatever the controller does."""
    from firmware_sim.faults import Fault

    channel = "fw-test-fault-flag"
    nodes = FirmwareNodes(config, CanPort(open_bus(BusOptions(channel=channel), lockstep=True)),
                          faults=[Fault("winch_fault_flag", "WINCH_L3", start_s=0.02)])
    controller = CanPort(open_bus(BusOptions(channel=channel), lockstep=True))
    _release(nodes)
    try:
        for k in range(5):
            _, brakes = _cycle(codec, nodes, controller, k)
        assert brakes[2] and brakes.sum() == 1  # only L3, and it says so
    finally:
        nodes.port.close()
        controller.close()


def _hung(proto, tension=300.0):
    set_setpoints(proto, tension)
    return proto


def test_physics_does_not_depend_on_how_its_steps_are_grouped(config):
    """advance(n dt) is n physics steps however the calls split them (the
    setpoints in flight, the walker's load table and the step count carry
    across calls): lock-step runs at any rate rest on the same physics."""
    whole, split = _hung(Prototype(config)), _hung(Prototype(config))
    dt = whole.dt
    for k in range(LOAD_BLOCK_STEPS // 10 + 20):  # past the first block of the load table
        for proto in (whole, split):
            set_setpoint(proto, 0, k % 8, 300.0 + 5.0 * (k % 3))
        whole.advance(10 * dt)
        for _ in range(10):
            split.advance(dt)
    for name in ("position", "velocity", "rotation", "omega"):
        np.testing.assert_array_equal(getattr(whole.states, name), getattr(split.states, name), err_msg=name)
    np.testing.assert_array_equal(whole.winches.tension, split.winches.tension)


def test_the_walker_load_tabulated_ahead_is_the_load_tabulated_when_needed(config):
    """After an answer the nodes tabulate the walker's load ahead (load_ahead):
    from the release on, the next period's load is then always there before
    its SYNC (no answer waits for it), and the physics is bit for bit the one
    that tabulates each block when a step first needs it."""
    ahead, needed = Prototype(config), Prototype(config)
    for proto in (ahead, needed):
        proto.hold_at_rest()
        proto.release_brakes()  # the walker steps on: the table is tabulated at the release
    period = config.control.period_s
    for _ in range(3 * LOAD_BLOCK_STEPS // round(period / ahead.dt)):  # across several blocks
        for proto in (ahead, needed):
            proto.advance(period)
        ahead.load_ahead()
        assert ahead.next_period_loaded
    for name in ("position", "velocity", "rotation", "omega"):
        np.testing.assert_array_equal(getattr(ahead.states, name), getattr(needed.states, name), err_msg=name)
    np.testing.assert_array_equal(ahead.winches.tension, needed.winches.tension)
    np.testing.assert_array_equal(read_sensors(ahead).foot_wrench, read_sensors(needed).foot_wrench)


def test_winch_answers_a_setpoint_after_the_drive_latency(config):
    """A new setpoint reaches the tension loop ``winch_latency_s`` later: until
    then a winch at rest holds its tension exactly."""
    proto = _hung(Prototype(config))
    proto.advance(proto.dt)
    set_setpoint(proto, 0, 0, 400.0)
    for _ in range(round(config.firmware.winch_latency_s / proto.dt)):
        proto.advance(proto.dt)
        assert proto.winches.tension[0, 0] == 300.0
    proto.advance(proto.dt)
    assert proto.winches.tension[0, 0] > 300.0


def test_the_foot_load_the_platform_takes_is_the_sensors_reading(config):
    """The physics takes the walker's load tabulated in the world frame; the
    noise-free sensor reading is the gait's foot wrench at the platform's
    rotation then (mid-stance of the left foot, after the ramp)."""
    quiet = dataclasses.replace(config, firmware=dataclasses.replace(config.firmware, force_noise_n=0.0,
                                                                     torque_noise_nm=0.0))
    proto = _hung(Prototype(quiet))
    proto.engage_brakes()
    walker = proto.walker[0]
    steps = round((config.gait.ramp_s + config.gait.stride_s) / proto.dt)
    while walker.stance_phase(steps * proto.dt) is None or walker.stance_phase(steps * proto.dt) < 0.3:
        steps += 1
    proto.advance(steps * proto.dt)
    expected = walker.foot_wrench(steps * proto.dt, proto.states.rotation[0])
    assert np.linalg.norm(expected[:3]) > 500.0
    np.testing.assert_allclose(read_sensors(proto).foot_wrench[0], expected, rtol=1e-12, atol=1e-9)


def test_the_wrench_noise_is_drawn_sample_by_sample_as_the_seed_gives_it(config):
    """The sensors' noise, drawn a block ahead, is the seeded generator's draws
    taken 12 at a time in order, across the end of a block too; no foot on the
    held rig, so the reading is the noise alone, and the encoders' lengths are
    the true ones on the encoder's grid."""
    fw = config.firmware
    proto = Prototype(config)
    proto.hold_at_rest()
    rng = np.random.default_rng(fw.seed)
    sigma = np.array([fw.force_noise_n] * 3 + [fw.torque_noise_nm] * 3)
    full_scale = np.array([fw.force_range_n] * 3 + [fw.torque_range_nm] * 3)
    for _ in range(NOISE_BLOCK_SAMPLES + 5):
        sample = read_sensors(proto)
        np.testing.assert_array_equal(sample.foot_wrench, np.clip(rng.normal(0.0, 1.0, (2, 6)) * sigma,
                                                                  -full_scale, full_scale))
    res = fw.encoder_resolution_m
    np.testing.assert_array_equal(sample.lengths, np.round(proto.cables()[0] / res) * res)


def _nodes_with(config, channel, *faults):
    """Nodes with ``faults`` on their own virtual channel, released, and the controller's end of it."""
    nodes = FirmwareNodes(config, CanPort(open_bus(BusOptions(channel=channel), lockstep=True)), faults=list(faults))
    _release(nodes)
    return nodes, CanPort(open_bus(BusOptions(channel=channel), lockstep=True))


def test_a_nan_wrench_reading_is_sent_flagged(config, codec):
    """No integer signal carries a NaN: the sensor node raises its saturation
    flag (its only status signal in the DBC) and goes on answering."""
    from firmware_sim.faults import Fault

    nodes, controller = _nodes_with(config, "fw-test-nan", Fault("wrench_nan", "FTS_L", start_s=0.02))
    try:
        answers = [_answer(codec, nodes, controller, k) for k in range(4)]
    finally:
        nodes.port.close()
        controller.close()
    assert answers[1]["FTS_L_FORCE"]["FTS_L_FORCE_Saturated"] == 0
    for a in answers[2:]:
        assert a["FTS_L_FORCE"]["FTS_L_FORCE_Saturated"] == 1 and a["FTS_L_TORQUE"]["FTS_L_TORQUE_Saturated"] == 1
        assert a["FTS_R_FORCE"]["FTS_R_FORCE_Saturated"] == 0


def test_a_drifting_tension_reading_drifts_from_the_tension_the_cable_carries(config, codec):
    from firmware_sim.faults import Fault

    nodes, controller = _nodes_with(config, "fw-test-drift", Fault("tension_drift", "WINCH_L5", start_s=0.02, value=1000.0))
    try:
        for k in range(5):
            answer = _answer(codec, nodes, controller, k)
        true = nodes.prototype.winches.tension[0, 4]
    finally:
        nodes.port.close()
        controller.close()
    # At t = 0.04 s, 0.02 s after the onset: 20 N above what the drive holds (within the signal's 0.05 N step).
    assert answer["WINCH_L5_FB"]["WINCH_L5_FB_Tension"] == pytest.approx(true + 20.0, abs=0.05)


def test_lost_syncs_are_not_answered_and_their_periods_run_at_the_next_one(config, codec):
    from firmware_sim.faults import Fault

    nodes, controller = _nodes_with(config, "fw-test-sync-loss", Fault("sync_loss", "RIG", start_s=0.03, end_s=0.05))
    try:
        for k in range(3):
            _answer(codec, nodes, controller, k)
        for k in (3, 4):
            nodes.handle(*_frame(codec, "SYNC", {"SYNC_Cycle": k}, k))
            assert controller.recv(timeout=0.05) is None  # no node heard it
        answer = _answer(codec, nodes, controller, 5)
    finally:
        nodes.port.close()
        controller.close()
    assert answer["WINCH_L1_FB"]["WINCH_L1_FB_Alive"] == 5  # stamped for cycle 5
    assert nodes.prototype.steps * nodes.prototype.dt == pytest.approx(5 * config.control.period_s)


def test_a_platform_target_freezes_all_its_encoders(config, codec):
    from firmware_sim.faults import Fault

    nodes, controller = _nodes_with(config, "fw-test-freeze-all", Fault("encoder_freeze", "WINCH_L", start_s=0.02))
    try:
        answers = [_answer(codec, nodes, controller, k, tension=20.0) for k in range(6)]
    finally:
        nodes.port.close()
        controller.close()

    def lengths(a, side):
        return [a[f"WINCH_{side}{i}_FB"][f"WINCH_{side}{i}_FB_CableLength"] for i in range(1, 9)]

    assert all(lengths(a, "L") == lengths(answers[2], "L") for a in answers[3:])
    assert lengths(answers[5], "R") != lengths(answers[2], "R")  # 20 N cannot hold the platforms: they move
    assert lengths(answers[2], "L") != lengths(answers[1], "L")


def _setpoints(codec, k, skip=()):
    """Cycle ``k``'s setpoint frames, each winch's tension its own and changing by cycle (none for ``skip``)."""
    return [_frame(codec, f"SETPOINT_{side}{i}",
                   {f"SETPOINT_{side}{i}_Tension": 150.0 + 10.0 * i + 15.0 * np.sin(0.7 * k + i)}, k)
            for side in "LR" for i in range(1, 9) if f"{side}{i}" not in skip]


def _answer_bytes(controller, codec):
    """One answer's frames as sent, by message name (the stamps, and the heartbeats between answers, left out)."""
    frames = {}
    while (msg := controller.recv(timeout=2.0)) is not None:
        name = codec.by_id(msg.arbitration_id).name
        if not name.startswith("HB_"):
            frames[name] = bytes(msg.data)
        if name == "FTS_R_TORQUE":
            return frames
    raise AssertionError(f"the answer stopped after {sorted(frames)}")


def _lockstep_and_wall_clock(config, name):
    """The nodes in lock-step and on the wall clock (driven by hand: no thread), each with its controller's end."""
    pairs = []
    for lockstep in (True, False):
        channel = f"fw-test-{name}-{lockstep}"
        nodes = FirmwareNodes(config, CanPort(open_bus(BusOptions(channel=channel), lockstep=lockstep)),
                              lockstep=lockstep)
        pairs.append((nodes, CanPort(open_bus(BusOptions(channel=channel), lockstep=lockstep))))
    return pairs


def test_a_wall_clock_answer_is_run_ahead_as_the_lock_step_one(config, codec):
    """On the wall clock the answer to SYNC(k+1) is ready before SYNC(k+1) comes:
    once cycle k's setpoints are all in (and the release that follows the first
    ones), the period k -> k+1 has run under them, and SYNC(k+1) runs no physics,
    only sends. It is the lock-step answer, byte for byte: the setpoints of cycle
    k act over k -> k+1 in both, and the readings, noise and walker's load with them."""
    (lock, lock_ctl), (wall, wall_ctl) = _lockstep_and_wall_clock(config, "ahead")
    release = _frame(codec, "BRAKE_CMD", {"BRAKE_CMD_Engage": 0, "BRAKE_CMD_Reason": 0}, 0)
    period_steps = round(config.control.period_s / config.firmware.physics_dt_s)
    try:
        for k in range(40):
            sync = _frame(codec, "SYNC", {"SYNC_Cycle": k}, k)
            steps = wall.prototype.steps
            for nodes in (lock, wall):
                nodes.handle(*sync)
            assert wall.prototype.steps == steps, f"SYNC({k}) ran physics on the wall clock"
            assert _answer_bytes(wall_ctl, codec) == _answer_bytes(lock_ctl, codec), f"answer to SYNC({k})"
            for frame in _setpoints(codec, k) + ([release] if k == 0 else []):
                for nodes in (lock, wall):
                    nodes.handle(*frame)
            # Before SYNC(k+1): the wall-clock nodes have run the period, the lock-step ones wait for it.
            assert wall.prototype.steps == lock.prototype.steps + period_steps
        assert not wall.prototype.winches.brake.any()
    finally:
        for nodes, controller in ((lock, lock_ctl), (wall, wall_ctl)):
            nodes.port.close()
            controller.close()


def test_a_brake_command_after_the_answer_was_run_ahead_is_in_that_answer(config, codec):
    """A BRAKE_CMD that comes after cycle k's setpoints (so after the answer to
    SYNC(k+1) was run ahead) acts from k+1 on, and the answer to SYNC(k+1)
    already reports every brake engaged, as a node reports its brake when asked."""
    (_, _), (wall, controller) = _lockstep_and_wall_clock(config, "brake-after")
    brake = {engage: _frame(codec, "BRAKE_CMD", {"BRAKE_CMD_Engage": engage, "BRAKE_CMD_Reason": 0}, 0)
             for engage in (0, 1)}
    try:
        for k, after in ((0, brake[0]), (1, None), (2, brake[1]), (3, None)):
            wall.handle(*_frame(codec, "SYNC", {"SYNC_Cycle": k}, k))
            answer = _answer_bytes(controller, codec)
            engaged = [codec[name].decode(data)[f"{name}_BrakeEngaged"]
                       for name, data in answer.items() if name.startswith("WINCH_")]
            assert engaged == [k != 1 and k != 2] * 16, f"SYNC({k})"  # held, released, released, engaged
            steps = wall.prototype.steps
            for frame in _setpoints(codec, k) + ([after] if after else []):
                wall.handle(*frame)
            # Run ahead once the setpoints are in and the rig released (cycle 0: by the release after them);
            # braked, the nodes wait for the period's AHEAD_SHARE instead (a release may follow).
            assert (wall.prototype.steps > steps) == (k < 3), f"cycle {k}"
    finally:
        wall.port.close()
        controller.close()


def test_a_skipped_sync_runs_its_periods_on_from_the_one_run_ahead(config, codec):
    """A controller that overran skips SYNC(k+1): at SYNC(k+2) the wall-clock nodes
    run the second period on from the one they ran ahead, so the winches and
    platforms are where lock-step's two periods put them (the wrench's noise
    aside: the answer sampled ahead drew its own)."""
    (lock, lock_ctl), (wall, wall_ctl) = _lockstep_and_wall_clock(config, "skip")
    release = _frame(codec, "BRAKE_CMD", {"BRAKE_CMD_Engage": 0, "BRAKE_CMD_Reason": 0}, 0)
    try:
        for k in (0, 1, 2, 4, 5):
            for nodes in (lock, wall):
                nodes.handle(*_frame(codec, "SYNC", {"SYNC_Cycle": k}, k))
            lock_answer, wall_answer = _answer_bytes(lock_ctl, codec), _answer_bytes(wall_ctl, codec)
            for name in lock_answer:
                if name.startswith(("WINCH_", "SIM_TRUTH")):
                    assert wall_answer[name] == lock_answer[name], f"{name} at SYNC({k})"
            for frame in _setpoints(codec, k) + ([release] if k == 0 else []):
                for nodes in (lock, wall):
                    nodes.handle(*frame)
        assert wall.elapsed == lock.elapsed == 5
    finally:
        for nodes, controller in ((lock, lock_ctl), (wall, wall_ctl)):
            nodes.port.close()
            controller.close()


def test_a_missing_setpoint_still_brakes_its_winch_with_answers_run_ahead(config, codec):
    """On the wall clock, a winch whose setpoints stop (the others' still coming)
    engages its brake after its setpoint timeout and says so in its answer, and
    only that winch: its cycles' setpoints never all come, so their answers are
    run ahead at the period's AHEAD_SHARE, and every SYNC is still answered."""
    import time

    channel = "fw-test-missing-one"
    nodes = FirmwareNodes(config, CanPort(open_bus(BusOptions(channel=channel))), lockstep=False)
    controller = CanPort(open_bus(BusOptions(channel=channel)))
    nodes.start()
    cycles = 4 * round(config.firmware.setpoint_timeout_s / config.control.period_s) + 10
    brake_of, released = {}, False  # the rig powers up held: released first, then L3's own brake
    try:
        for k in range(cycles):
            controller.send(*_frame(codec, "SYNC", {"SYNC_Cycle": k}, k))
            answer = _answer_bytes(controller, codec)
            brake_of = {name: codec[name].decode(data)[f"{name}_BrakeEngaged"]
                        for name, data in answer.items() if name.startswith("WINCH_")}
            for frame in _setpoints(codec, k, skip=("L3",) if k >= 2 else ()):
                controller.send(*frame)
            if k == 0:
                controller.send(*_frame(codec, "BRAKE_CMD", {"BRAKE_CMD_Engage": 0, "BRAKE_CMD_Reason": 0}, 0))
            time.sleep(config.control.period_s)
            released |= not any(brake_of.values())
            if released and brake_of["WINCH_L3_FB"] == 1:
                break
    finally:
        nodes.stop()
        controller.close()
    assert nodes.error is None
    assert released and brake_of["WINCH_L3_FB"] == 1, f"L3 not braked after {cycles} cycles without its setpoint"
    assert [name for name, engaged in brake_of.items() if engaged] == ["WINCH_L3_FB"]
