"""The answers of the REST API as pydantic models: what ``/openapi.json`` shows an integrator.

One model per concept, reused wherever the concept appears (a drive, a fault, a job record,
a plan summary). The models are written from what the routes, the job runner, the hardware
facade and the storage build; they describe those bodies, they do not reshape them:

- every model allows extra keys and the validated routes use ``response_model_exclude_unset``,
  so an answer has exactly the keys its dict had (optional keys stay absent, not ``null``);
- :data:`Number` keeps an integer an integer and a float a float (pydantic's ``float`` would
  turn ``3`` into ``3.0``).

The plans' answers are in :mod:`app.api.plan_responses`, on the vocabulary defined here.
"""
from __future__ import annotations

from typing import Annotated, Any, Literal, TypeAlias, TypeVar

from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema
from pydantic.json_schema import SkipJsonSchema
from starlette.responses import Response, StreamingResponse

from ..jobs.states import JobState

#: a JSON number as produced: an int stays an int, a float a float
Number = Annotated[float | int, WithJsonSchema({"type": "number"})]
#: per axis (x, y, z, c) a number
AxisValues = dict[str, Number]

_T = TypeVar("_T")
#: a key an answer may lack but never has as ``null``: ``None`` is only the unset default, which
#: ``response_model_exclude_unset`` leaves out, so the schema shows the type without ``null``
Omittable: TypeAlias = _T | SkipJsonSchema[None]


class Answer(BaseModel):
    model_config = ConfigDict(extra="allow")


# ---- errors --------------------------------------------------------------------------------
class Problem(Answer):
    field: str | None = Field(None, description="dotted path of the field")
    rule: str = Field(description="the rule the value broke")


class VerificationDetail(Answer):
    layer: int | None
    t_s: Number | None
    axis: str | None
    quantity: str | None
    value: Number | None
    limit: Number | None


class Fault(Answer):
    """A drive's decoded fault (EMCY, statusword, timeouts)."""
    node_id: int
    source: str = Field(description="emcy, statusword, tpdo-timeout, heartbeat-timeout, "
                                    "following-error or host")
    emcy_code: int | None
    emcy_hex: str | None
    error_register: int | None
    register_bits: list[str]
    error_code_603f: int | None
    text: str
    description: str


class ErrorBody(Answer):
    """Every error answer (``app.api.errors``)."""
    error: str = Field(description="stable code, e.g. not_found, busy, validation_error")
    detail: str = Field(description="one line for a human")
    field: str | None = Field(None, description="dotted path of the offending field")
    problems: list[Problem] | None = Field(None, description="validation_error: every problem")
    verification: VerificationDetail | None = Field(
        None, description="verification_failed: where and what broke the limit")
    fault: Fault | None = Field(None, description="drive_fault and motion failures")
    observed: Any = Field(None, description="drive_timeout: what was seen instead")
    node_id: int | None = Field(None, description="drive_timeout: the drive")


# ---- reasons -------------------------------------------------------------------------------
_CODE = ("a key of the reason table (app/reasons.py, listed in docs/service.md): the console "
         "says it in the operator's language; empty for a text recorded without one")


class Coded(Answer):
    code: str = Field(description=_CODE)
    args: dict[str, Any]


class Reasoned(Answer):
    reason: str = Field(description="why, in English")
    reason_code: str = Field(description=_CODE)
    reason_args: dict[str, Any] = Field(description="the values the reason's text names")


# ---- health --------------------------------------------------------------------------------
class ActiveJob(Answer):
    id: str
    state: JobState


class StorageHealth(Reasoned):
    """Whether the data directory takes writes; while it does not, the records of what
    happened (job states, checkpoints, alarms, audit rows) wait in memory, in order."""
    writable: bool
    waiting: int = Field(description="records waiting to be written")
    dropped: int = Field(description="records lost since the start (more waited than are kept)")


class Health(Reasoned):
    status: Literal["ok", "degraded"]
    drives_ready: bool
    storage: StorageHealth
    active_job: ActiveJob | None
    alarms_unacknowledged: int = Field(description="alarms no operator has acknowledged yet")
    uptime_s: Number


# ---- drives --------------------------------------------------------------------------------
class Drive(Answer):
    """One drive as the hardware facade reports it."""
    axis: str
    node_id: int
    state: str = Field(description="CiA 402 state")
    statusword: int | None
    statusword_hex: str | None
    position: int | None = Field(description="actual position [pulses]")
    following_error: int = Field(description="[pulses]")
    referenced: bool
    alarm: bool
    last_fault: Fault | None
    tpdo_age_cycles: int | None
    heartbeat_state: str | None
    heartbeat_age_ms: Number | None


class DriveOverview(Reasoned):
    ready: bool
    drives: list[Drive]


class DriveList(Answer):
    drives: list[Drive]


class QuickStop(Answer):
    stopped_job: str | None = Field(description="the job stopping along its path, if any")
    detail: str


# ---- jobs ----------------------------------------------------------------------------------
class StateChange(Reasoned):
    at: Number = Field(description="unix time [s]")
    state: JobState


class Checkpoint(Answer):
    layer: int
    cycle: int
    at: Number


class JobRun(Answer):
    """One streaming run of a job (the first, or a resume)."""
    run: int
    start_layer: int
    plan_first_cycle: int
    prefix_cycles: int
    started_at: Number
    ended_at: Number | None
    result: str
    cycles_acked: int


class Timing(Answer):
    lateness_p50_us: Number | None = None
    lateness_p99_us: Number | None = None
    lateness_max_us: Number | None = None
    deadline_misses: int | None = None
    enobufs_retries: int | None = None


class StreamState(Answer):
    state: str
    rate: Number
    cycle_sent: int
    cycle_acked: int
    message: str


class StreamDrive(Answer):
    """A drive as the running stream last saw it."""
    node_id: int
    statusword: int | None
    actual: int | None
    following_error: int
    tpdo_age_cycles: int | None


class RecipeRef(Answer):
    id: str
    name: str = Field(description="the recipe's name at that version")
    version: int


class JobRecord(Reasoned):
    id: str
    plan_id: str
    created_at: Number
    updated_at: Number
    created_by: str
    state: JobState
    start_layer: int
    last_completed_layer: int
    last_cycle_acked: int
    stats: dict[str, Any] = Field(description="final timing and, when faulted, the cause")
    recipe: Omittable[RecipeRef] = Field(None, description="the recipe version its plan was "
                                                           "made from, if any")


class OverrideChange(Answer):
    at: Number
    by: str
    percent: Number
    effective_percent: Number | None = Field(
        description="what the path allowed where the job stood (null: not read back)")


class Override(Answer):
    """The feed override: the rest of the stream at ``percent`` of its planned rate along the
    same path."""
    percent: Number = Field(description="asked for, 0 (a hold) to 150")
    effective_percent: Number | None = Field(
        description="what the stream heads for now: above 100 only where the axis limits "
                    "allow; null when the job is not streaming")
    changes: list[OverrideChange]


class JobStatus(JobRecord):
    """A job with its history and progress; ``layer``, ``stream`` and ``drives`` while it is
    active."""
    history: list[StateChange]
    checkpoints: list[Checkpoint]
    runs: list[JobRun]
    n_layers: int
    n_cycles: int
    layer: int | None = None
    stream: StreamState | None = None
    timing: Timing | None
    drives: list[StreamDrive] | list[Drive] | None = None
    cycle: int = Field(description="last plan cycle acknowledged by the drives")
    last_event_id: int = Field(description="subscribe to the event stream from here")
    percent: Number
    eta_s: Number | None
    override: Override


class JogMotion(Answer):
    """A jog: one axis moved by hand."""
    id: str
    axis: str
    mode: Literal["continuous", "step"]
    target: Number = Field(description="where its profile ends [mm or deg]: the step's end, or "
                                       "the soft limit of a hold-to-run")
    by: str
    state: str = Field(description="the stream's state: running, stopping, completed, halted …")
    lease_ms: int | None = Field(description="a hold-to-run jog stops unless renewed within "
                                             "this; null for a step (it needs no renewal)")
    message: str


class JogAxis(Answer):
    axis: str
    unit: str
    jog_v: Number = Field(description="axes.*.jog_v [unit/s]")
    steps: list[Number]
    min: Number
    max: Number
    position: Number | None
    referenced: bool


class JogInfo(Answer):
    jog: JogMotion | None = Field(description="the jog in motion, or null")
    lease_ms: int
    axes: list[JogAxis]


class JogStopped(Answer):
    jog: JogMotion | None = Field(description="the jog that was stopped, or null: none moved")


class JobList(Answer):
    items: list[JobRecord]


# ---- machine, session, logs ----------------------------------------------------------------
class AxisInfo(Answer):
    unit: str
    v_max: Number
    a_max: Number
    j_max: Number | None = Field(description="null: no jerk limit")
    min: Number
    max: Number
    pulses_per_unit: Number


class ServiceInUse(Answer):
    """The ``[service]`` section as this process uses it (no token is ever shown)."""
    host: str | None
    port: int | None
    data_dir: str
    operator_token: Literal["configured", "none"]
    viewer_token: Literal["configured", "none"]


class MachineInfo(Answer):
    config: dict[str, Any] = Field(description="the machine config file (tokens masked)")
    config_hash: str
    cycle_ms: Number
    bus_load_percent: Number
    simulated: bool
    axes: dict[str, AxisInfo]
    data_dir: str
    service: ServiceInUse


class SessionInfo(Answer):
    role: Literal["viewer", "operator"]
    name: str
    csrf_token: str = Field(description="send as X-CSRF-Token with every POST and DELETE")
    expires_at: Number


AlarmState = Literal["active_unacknowledged", "active_acknowledged", "cleared_unacknowledged",
                     "normal"]


class FaultEntry(Answer):
    """One alarm: a drive fault stays active until the drives are reset; a job the service
    stopped (``job_fault``) is cleared when recorded. Both wait for an acknowledgement."""
    id: int
    at: Number
    job_id: str | None
    code: str
    message: str = Field(description="what happened, in English")
    message_code: str = Field(description=_CODE)
    message_args: dict[str, Any] = Field(description="the values the message's text names")
    detail: dict[str, Any]
    state: AlarmState = Field(description="ISA-18.2: active or cleared, acknowledged or not")
    cleared_at: Number | None
    acked_at: Number | None
    acked_by: str | None


class AlarmCounts(Answer):
    unacknowledged: int
    active: int
    total: int


class FaultLog(Answer):
    items: list[FaultEntry]
    counts: AlarmCounts


class Acknowledged(Answer):
    acknowledged: list[int] = Field(description="the alarms acknowledged by this request")
    counts: AlarmCounts


class AuditEntry(Answer):
    id: int
    at: Number
    who: str
    role: str
    action: str
    target: str
    result: str = Field(description="ok, or refused:<error code>")
    detail: str
    params: dict[str, Any]


class AuditLog(Answer):
    items: list[AuditEntry]


# ---- non-JSON answers (documentation: the routes build their responses) ---------------------
class SVGResponse(Response):
    media_type = "image/svg+xml"


class EventStreamResponse(StreamingResponse):
    media_type = "text/event-stream"
