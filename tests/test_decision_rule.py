"""Eq. 6.4 edge cases."""
import numpy as np

from jaxtrav.baseline.decision import decide
from jaxtrav.env.traverse import STOP


def test_argmax_when_known_and_positive():
    a, probe = decide(np.array([[0.1, 0.9, 0.3, 0.2]]), np.array([-0.5]))
    assert a[0] == 1 and not probe[0]


def test_gate_at_or_above_eps_stops_and_probes():
    a, probe = decide(np.array([[0.1, 0.9, 0.3, 0.2]] * 2), np.array([0.25, 0.9]), eps=0.25)
    assert list(a) == [STOP, STOP] and probe.all()
    a, probe = decide(np.array([[0.1, 0.9, 0.3, 0.2]]), np.array([0.2499]), eps=0.25)
    assert a[0] == 1 and not probe[0]


def test_no_positive_q_stops_without_probing():
    a, probe = decide(np.array([[-0.1, 0.0, -1.0, -0.5]]), np.array([-0.5]))
    assert a[0] == STOP and not probe[0]


def test_ties_go_to_the_first_configuration():
    a, _ = decide(np.array([[0.5, 0.5, 0.5, 0.5]]), np.array([0.0]))
    assert a[0] == 0


def test_eps_is_configurable():
    a, probe = decide(np.array([[0.1, 0.2, 0.9, 0.0]]), np.array([0.3]), eps=0.5)
    assert a[0] == 2 and not probe[0]
