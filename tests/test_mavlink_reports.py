"""What the vehicle tells a ground station in STATUSTEXT beyond commands: a speed above the
envelope (issue 11: clamped and said) and a fleet's near misses and collisions (issue 13)."""

from __future__ import annotations

from mavlink_support import HOME, NAN, A, Harness, geo_deg

from protocol.mavlink.dialect import mavlink as mav
from sitl.core.separation import Collision, NearMiss


def _texts(h: Harness) -> list[tuple[int, str]]:
    """(severity, text) of each STATUSTEXT, a text sent in chunks (one id, chunk_seq 0, 1, ...) joined."""
    texts, chunked = [], {}
    for m in h.take("STATUSTEXT"):
        if m.id == 0:
            texts.append((m.severity, m.text))
        elif m.id in chunked:
            chunked[m.id][1].append(m.text)
        else:
            chunked[m.id] = (m.severity, [m.text])
            texts.append(chunked[m.id])
    return [(s, t if isinstance(t, str) else "".join(t)) for s, t in texts]


def test_a_speed_above_the_envelope_is_accepted_clamped_and_said():
    h = Harness()
    h.takeoff_to_hold()
    cruise = h.vehicle.envelope.cruise_speed_mm_s / 1e3
    assert h.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1, 3 * cruise) == A
    assert h.command(mav.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, *geo_deg(HOME, 200, 0), HOME.alt_m + 3) == A
    h.run_until(lambda: any("above the envelope" in m.text for m in h.inbox if m.get_type() == "STATUSTEXT"),
                400)
    said = [t for s, t in _texts(h) if "above the envelope" in t]
    assert said == [f"Speed {3 * cruise:g} m/s above the envelope: flying {cruise:g} m/s"]


def test_near_misses_and_collisions_reach_the_ground_station():
    h = Harness()
    h.link.after_step([NearMiss(0, 2, 3.5), Collision(50, 2, 1.2, 4.0)], h.now)
    h.collect()
    texts = _texts(h)
    assert (mav.MAV_SEVERITY_WARNING, "Near miss: robot 2 at 3.50 m") in texts
    assert (mav.MAV_SEVERITY_CRITICAL, "Collision with robot 2: 1.20 m apart, closing at 4.00 m/s") in texts
