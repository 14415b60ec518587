"""check_dynamics: every built-in model passes; a wrong derivative is caught."""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan.errors import ParameterError
from sqp_tan.world.derivative_check import check_dynamics
from sqp_tan.world.dynamics import DYNAMICS, DoubleIntegrator, DragDoubleIntegrator


@pytest.mark.parametrize("name", sorted(DYNAMICS.names()))
def test_every_registered_model_passes(name):
    from sqp_tan.world.model import WorldModel

    # the factory of the default world (a model of another state size, such as the
    # 7-state "biased-altimeter", needs a scenario of its size, but not its factory)
    model = DYNAMICS.get(name)(WorldModel())
    report = check_dynamics(model, points=4, seed=1)
    assert report.ok, report


def test_strong_drag_passes():
    report = check_dynamics(DragDoubleIntegrator(dt=5.0, Q=np.eye(6), drag=5e-3), seed=2)
    assert report.ok and max(report.errors.values()) < 1e-7, report


class WrongTensor(DragDoubleIntegrator):
    """jac_x_dx off by 1 % in one entry: a typical slip in a hand derivation."""

    def jac_x_dx(self, x, u):
        t = np.array(super().jac_x_dx(x, u), copy=True)
        t[..., 3, 3, 3] *= 1.01
        return t


class WrongShape(DoubleIntegrator):
    def jac_u(self, x, u):
        return np.zeros((6, 2))


def test_a_wrong_derivative_is_caught():
    report = check_dynamics(WrongTensor(dt=5.0, Q=np.eye(6), drag=5e-3), seed=3)
    assert not report.ok
    assert report.errors["jac_x_dx"] > 1e-4 and report.errors["jac_x"] < 1e-7
    assert "FAILED" in repr(report)


def test_a_wrong_shape_is_named():
    with pytest.raises(ParameterError, match=r"jac_u: derivative of shape \(6, 2\)"):
        check_dynamics(WrongShape(dt=5.0, Q=np.eye(6)), seed=0)


def test_a_model_without_the_protocol_is_refused():
    with pytest.raises(ParameterError, match=r"no method step\(\)"):
        check_dynamics(object(), seed=0)
