"""Every error type of the planning core and the job layer survives pickle intact: the planner
runs in a worker process and its errors travel back pickled (an error that does not unpickle
breaks the worker pool and turns a 422 into a 503)."""
from __future__ import annotations

import pickle

import pytest

from app.jobs import errors as job_errors
from app.planning import errors as planning_errors


def _subclasses(base):
    out = {base}
    for sub in base.__subclasses__():
        out |= _subclasses(sub)
    return out


def _sample(cls):
    if issubclass(cls, planning_errors.VerificationFailed):
        return cls("layer 0 deviates", layer=0, t_s=1.5, axis="xy", value=3.8, limit=1.0,
                   quantity="deviation", field="cleaning.waypoints_per_layer")
    if issubclass(cls, job_errors.MotionFailed):
        return cls("drive x faulted", detail={"node_id": 1, "code": "0x8611"})
    return cls("refused for a reason", field="some.field")


PLANNING = sorted(_subclasses(planning_errors.PlanningError), key=lambda c: c.__name__)
JOBS = sorted(_subclasses(job_errors.JobError), key=lambda c: c.__name__)


@pytest.mark.parametrize("cls", PLANNING + JOBS, ids=lambda c: c.__name__)
def test_error_round_trips_through_pickle(cls):
    err = _sample(cls)
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is cls
    assert str(back) == str(err)
    assert back.args == err.args
    assert vars(back) == vars(err)


def test_every_known_type_is_covered():
    names = {c.__name__ for c in PLANNING + JOBS}
    assert {"VerificationFailed", "InfeasiblePlan", "InvalidRequest", "MotionFailed",
            "NotFound", "Busy", "NotReady", "InvalidTransition", "PlanMismatch"} <= names
