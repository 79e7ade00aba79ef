"""Injected faults against the real daemon over CAN (HIL test 3), on one shared rig.

In a module of its own so that the shared rig is torn down before the other HIL tests run
(two rigs at once on two cores made the timing tests flaky).
"""

from __future__ import annotations

import json
import time

import pytest

from tests.hil.conftest import rerun_if_rig_stalled
from tests.hil.test_hil import DETECTION_BOUND_S

pytestmark = [pytest.mark.hil, rerun_if_rig_stalled]


FAULT_CASES = [
    ("fin_dropout", "fin_sensor_timeout"),
    ("swash_dropout", "swash_sensor_timeout"),
    ("fin_bad_crc", "fin_sensor_e2e"),
    ("swash_bad_crc", "swash_sensor_e2e"),
    ("fin_frozen", "fin_sensor_e2e"),
    ("swash_counter_jump=5", "swash_sensor_e2e"),
    ("charge=0.5", "charge_pressure_low"),
    ("pressure_offset=15", "hpu_overpressure"),
    ("oil_temperature=80", "oil_temperature_high"),
    ("oil_level=5", "oil_level_low"),
    ("pause", "fin_sensor_timeout"),
]


@pytest.mark.parametrize(("fault", "name"), FAULT_CASES, ids=[c[0] for c in FAULT_CASES])
def test_injected_fault_is_named_valve_neutral_and_reset_restores(shared_session, fault, name):
    s = shared_session
    rig = s.rig
    if s.fault_file.exists() and json.loads(s.fault_file.read_text()):
        s.inject()  # an earlier attempt failed with its fault still injected: clear it first
        time.sleep(0.3)
    s.reset_to_standby()
    s.local_setpoint(5.0)
    rig.wait_for(lambda st: abs(st["fin_angle_deg"] - 5.0) < 0.5, 5.0)
    t_inject = s.inject(fault)
    st = rig.wait_for(lambda st: name in st["faults"], DETECTION_BOUND_S + 0.5)
    t_seen = time.monotonic()
    assert st["mode"] == "FAULT"
    # Status frame on the bus names it too, and the valve is neutral within one tick of the
    # trip (seen here through the bus, so within the detection bound).
    time.sleep(0.1)
    assert name in s.listener.status_faults_since(t_inject)
    t_neutral = s.listener.first_neutral_after(t_inject)
    assert t_neutral is not None and t_neutral - t_inject <= DETECTION_BOUND_S
    # The fin does not move afterwards: the swashplate (or fin) stays put.
    t_hold = time.monotonic()
    time.sleep(0.5)
    if not name.startswith("swash") and fault != "pause":
        assert s.listener.swash_range_since(t_hold) < 1.0
    if not name.startswith("fin") and fault != "pause":
        assert s.listener.fin_range_since(t_hold) < 0.5
    # Reset is refused while the cause is present (for latched sensor/HPU causes) …
    rc, out = rig.finctl("reset")
    # a timeout, an HPU level, a paused node or a sensor failing E2E: present all the while
    # it is injected. (Before, rc 0 or not was not checked at all. Before the E2E window
    # (5 bad of the last 20 frames), a run of bad frames could restart between two frames
    # arriving together over the ptys and let a reset through: the E2E cases accepted
    # either outcome.)
    assert rc == 1 and "refused" in out and rig.status()["mode"] == "FAULT", (rc, out)
    # … and accepted once it is gone; control is restored.
    s.inject()
    time.sleep(0.3)
    s.reset_to_standby()
    s.local_setpoint(-5.0)
    rig.wait_for(lambda st: abs(st["fin_angle_deg"] + 5.0) < 0.5, 5.0)
    print(
        f"{fault}: detected {t_seen - t_inject:.3f} s, valve neutral {t_neutral - t_inject:.3f} s"
    )
