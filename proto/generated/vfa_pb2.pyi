from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ControllerMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CONTROLLER_MODE_UNSPECIFIED: _ClassVar[ControllerMode]
    CONTROLLER_MODE_BASELINE: _ClassVar[ControllerMode]
    CONTROLLER_MODE_RD1: _ClassVar[ControllerMode]
    CONTROLLER_MODE_RD2: _ClassVar[ControllerMode]

class ClockMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CLOCK_MODE_UNSPECIFIED: _ClassVar[ClockMode]
    CLOCK_MODE_LOCKSTEP: _ClassVar[ClockMode]
    CLOCK_MODE_REALTIME: _ClassVar[ClockMode]

class Severity(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SEVERITY_UNSPECIFIED: _ClassVar[Severity]
    SEVERITY_DEBUG: _ClassVar[Severity]
    SEVERITY_INFO: _ClassVar[Severity]
    SEVERITY_NOTICE: _ClassVar[Severity]
    SEVERITY_WARNING: _ClassVar[Severity]
    SEVERITY_ERROR: _ClassVar[Severity]
    SEVERITY_CRITICAL: _ClassVar[Severity]
CONTROLLER_MODE_UNSPECIFIED: ControllerMode
CONTROLLER_MODE_BASELINE: ControllerMode
CONTROLLER_MODE_RD1: ControllerMode
CONTROLLER_MODE_RD2: ControllerMode
CLOCK_MODE_UNSPECIFIED: ClockMode
CLOCK_MODE_LOCKSTEP: ClockMode
CLOCK_MODE_REALTIME: ClockMode
SEVERITY_UNSPECIFIED: Severity
SEVERITY_DEBUG: Severity
SEVERITY_INFO: Severity
SEVERITY_NOTICE: Severity
SEVERITY_WARNING: Severity
SEVERITY_ERROR: Severity
SEVERITY_CRITICAL: Severity

class Surfaces(_message.Message):
    __slots__ = ("d_ac", "d_ao", "d_ec", "d_eo", "thrust")
    D_AC_FIELD_NUMBER: _ClassVar[int]
    D_AO_FIELD_NUMBER: _ClassVar[int]
    D_EC_FIELD_NUMBER: _ClassVar[int]
    D_EO_FIELD_NUMBER: _ClassVar[int]
    THRUST_FIELD_NUMBER: _ClassVar[int]
    d_ac: float
    d_ao: float
    d_ec: float
    d_eo: float
    thrust: float
    def __init__(self, d_ac: _Optional[float] = ..., d_ao: _Optional[float] = ..., d_ec: _Optional[float] = ..., d_eo: _Optional[float] = ..., thrust: _Optional[float] = ...) -> None: ...

class PlantState(_message.Message):
    __slots__ = ("v", "alpha", "h", "theta", "q", "eta", "eta_dot")
    V_FIELD_NUMBER: _ClassVar[int]
    ALPHA_FIELD_NUMBER: _ClassVar[int]
    H_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    ETA_FIELD_NUMBER: _ClassVar[int]
    ETA_DOT_FIELD_NUMBER: _ClassVar[int]
    v: float
    alpha: float
    h: float
    theta: float
    q: float
    eta: float
    eta_dot: float
    def __init__(self, v: _Optional[float] = ..., alpha: _Optional[float] = ..., h: _Optional[float] = ..., theta: _Optional[float] = ..., q: _Optional[float] = ..., eta: _Optional[float] = ..., eta_dot: _Optional[float] = ...) -> None: ...

class Matrix(_message.Message):
    __slots__ = ("rows", "cols", "data")
    ROWS_FIELD_NUMBER: _ClassVar[int]
    COLS_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    rows: int
    cols: int
    data: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, rows: _Optional[int] = ..., cols: _Optional[int] = ..., data: _Optional[_Iterable[float]] = ...) -> None: ...

class Truth(_message.Message):
    __slots__ = ("sim_time_us", "seq", "state", "az", "surfaces_commanded", "surfaces_actual", "surfaces_effective", "sensor_seq", "answered_sample_sim_time_us", "active_faults", "wind")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    AZ_FIELD_NUMBER: _ClassVar[int]
    SURFACES_COMMANDED_FIELD_NUMBER: _ClassVar[int]
    SURFACES_ACTUAL_FIELD_NUMBER: _ClassVar[int]
    SURFACES_EFFECTIVE_FIELD_NUMBER: _ClassVar[int]
    SENSOR_SEQ_FIELD_NUMBER: _ClassVar[int]
    ANSWERED_SAMPLE_SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FAULTS_FIELD_NUMBER: _ClassVar[int]
    WIND_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    state: PlantState
    az: float
    surfaces_commanded: Surfaces
    surfaces_actual: Surfaces
    surfaces_effective: Surfaces
    sensor_seq: int
    answered_sample_sim_time_us: int
    active_faults: _containers.RepeatedScalarFieldContainer[str]
    wind: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., state: _Optional[_Union[PlantState, _Mapping]] = ..., az: _Optional[float] = ..., surfaces_commanded: _Optional[_Union[Surfaces, _Mapping]] = ..., surfaces_actual: _Optional[_Union[Surfaces, _Mapping]] = ..., surfaces_effective: _Optional[_Union[Surfaces, _Mapping]] = ..., sensor_seq: _Optional[int] = ..., answered_sample_sim_time_us: _Optional[int] = ..., active_faults: _Optional[_Iterable[str]] = ..., wind: _Optional[_Iterable[float]] = ...) -> None: ...

class ControlTelemetry(_message.Message):
    __slots__ = ("sim_time_us", "seq", "az", "az_cmd", "eta", "eta_cmd", "q", "mode", "failsafe", "failsafe_reason", "adaptation_frozen", "surface_cmd", "u_cmd", "u_baseline", "y", "y_crm", "e_y", "x_crm", "schedule_eta", "sensor_seq", "missed_samples")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    AZ_FIELD_NUMBER: _ClassVar[int]
    AZ_CMD_FIELD_NUMBER: _ClassVar[int]
    ETA_FIELD_NUMBER: _ClassVar[int]
    ETA_CMD_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    FAILSAFE_FIELD_NUMBER: _ClassVar[int]
    FAILSAFE_REASON_FIELD_NUMBER: _ClassVar[int]
    ADAPTATION_FROZEN_FIELD_NUMBER: _ClassVar[int]
    SURFACE_CMD_FIELD_NUMBER: _ClassVar[int]
    U_CMD_FIELD_NUMBER: _ClassVar[int]
    U_BASELINE_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Y_CRM_FIELD_NUMBER: _ClassVar[int]
    E_Y_FIELD_NUMBER: _ClassVar[int]
    X_CRM_FIELD_NUMBER: _ClassVar[int]
    SCHEDULE_ETA_FIELD_NUMBER: _ClassVar[int]
    SENSOR_SEQ_FIELD_NUMBER: _ClassVar[int]
    MISSED_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    az: float
    az_cmd: float
    eta: float
    eta_cmd: float
    q: float
    mode: ControllerMode
    failsafe: bool
    failsafe_reason: str
    adaptation_frozen: bool
    surface_cmd: Surfaces
    u_cmd: _containers.RepeatedScalarFieldContainer[float]
    u_baseline: _containers.RepeatedScalarFieldContainer[float]
    y: _containers.RepeatedScalarFieldContainer[float]
    y_crm: _containers.RepeatedScalarFieldContainer[float]
    e_y: _containers.RepeatedScalarFieldContainer[float]
    x_crm: _containers.RepeatedScalarFieldContainer[float]
    schedule_eta: float
    sensor_seq: int
    missed_samples: int
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., az: _Optional[float] = ..., az_cmd: _Optional[float] = ..., eta: _Optional[float] = ..., eta_cmd: _Optional[float] = ..., q: _Optional[float] = ..., mode: _Optional[_Union[ControllerMode, str]] = ..., failsafe: _Optional[bool] = ..., failsafe_reason: _Optional[str] = ..., adaptation_frozen: _Optional[bool] = ..., surface_cmd: _Optional[_Union[Surfaces, _Mapping]] = ..., u_cmd: _Optional[_Iterable[float]] = ..., u_baseline: _Optional[_Iterable[float]] = ..., y: _Optional[_Iterable[float]] = ..., y_crm: _Optional[_Iterable[float]] = ..., e_y: _Optional[_Iterable[float]] = ..., x_crm: _Optional[_Iterable[float]] = ..., schedule_eta: _Optional[float] = ..., sensor_seq: _Optional[int] = ..., missed_samples: _Optional[int] = ...) -> None: ...

class Adaptation(_message.Message):
    __slots__ = ("sim_time_us", "seq", "mode", "frozen", "lambda_norm", "psi1_norm", "psi2_norm", "psi_m_norm", "lambda_matrix", "psi1_matrix", "psi2_matrix", "psi_m_matrix", "projection_active")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    FROZEN_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_NORM_FIELD_NUMBER: _ClassVar[int]
    PSI1_NORM_FIELD_NUMBER: _ClassVar[int]
    PSI2_NORM_FIELD_NUMBER: _ClassVar[int]
    PSI_M_NORM_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_MATRIX_FIELD_NUMBER: _ClassVar[int]
    PSI1_MATRIX_FIELD_NUMBER: _ClassVar[int]
    PSI2_MATRIX_FIELD_NUMBER: _ClassVar[int]
    PSI_M_MATRIX_FIELD_NUMBER: _ClassVar[int]
    PROJECTION_ACTIVE_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    mode: ControllerMode
    frozen: bool
    lambda_norm: float
    psi1_norm: float
    psi2_norm: float
    psi_m_norm: float
    lambda_matrix: Matrix
    psi1_matrix: Matrix
    psi2_matrix: Matrix
    psi_m_matrix: Matrix
    projection_active: bool
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., mode: _Optional[_Union[ControllerMode, str]] = ..., frozen: _Optional[bool] = ..., lambda_norm: _Optional[float] = ..., psi1_norm: _Optional[float] = ..., psi2_norm: _Optional[float] = ..., psi_m_norm: _Optional[float] = ..., lambda_matrix: _Optional[_Union[Matrix, _Mapping]] = ..., psi1_matrix: _Optional[_Union[Matrix, _Mapping]] = ..., psi2_matrix: _Optional[_Union[Matrix, _Mapping]] = ..., psi_m_matrix: _Optional[_Union[Matrix, _Mapping]] = ..., projection_active: _Optional[bool] = ...) -> None: ...

class RateGroupTiming(_message.Message):
    __slots__ = ("name", "rate_hz", "cycles", "overruns", "jitter_p50_us", "jitter_p95_us", "jitter_p99_us", "jitter_max_us", "exec_p50_us", "exec_p99_us", "exec_max_us")
    NAME_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    CYCLES_FIELD_NUMBER: _ClassVar[int]
    OVERRUNS_FIELD_NUMBER: _ClassVar[int]
    JITTER_P50_US_FIELD_NUMBER: _ClassVar[int]
    JITTER_P95_US_FIELD_NUMBER: _ClassVar[int]
    JITTER_P99_US_FIELD_NUMBER: _ClassVar[int]
    JITTER_MAX_US_FIELD_NUMBER: _ClassVar[int]
    EXEC_P50_US_FIELD_NUMBER: _ClassVar[int]
    EXEC_P99_US_FIELD_NUMBER: _ClassVar[int]
    EXEC_MAX_US_FIELD_NUMBER: _ClassVar[int]
    name: str
    rate_hz: float
    cycles: int
    overruns: int
    jitter_p50_us: float
    jitter_p95_us: float
    jitter_p99_us: float
    jitter_max_us: float
    exec_p50_us: float
    exec_p99_us: float
    exec_max_us: float
    def __init__(self, name: _Optional[str] = ..., rate_hz: _Optional[float] = ..., cycles: _Optional[int] = ..., overruns: _Optional[int] = ..., jitter_p50_us: _Optional[float] = ..., jitter_p95_us: _Optional[float] = ..., jitter_p99_us: _Optional[float] = ..., jitter_max_us: _Optional[float] = ..., exec_p50_us: _Optional[float] = ..., exec_p99_us: _Optional[float] = ..., exec_max_us: _Optional[float] = ...) -> None: ...

class Timing(_message.Message):
    __slots__ = ("sim_time_us", "seq", "clock", "rate_groups", "telemetry_dropped", "realtime_factor", "realtime", "missed_deadlines")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    CLOCK_FIELD_NUMBER: _ClassVar[int]
    RATE_GROUPS_FIELD_NUMBER: _ClassVar[int]
    TELEMETRY_DROPPED_FIELD_NUMBER: _ClassVar[int]
    REALTIME_FACTOR_FIELD_NUMBER: _ClassVar[int]
    REALTIME_FIELD_NUMBER: _ClassVar[int]
    MISSED_DEADLINES_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    clock: ClockMode
    rate_groups: _containers.RepeatedCompositeFieldContainer[RateGroupTiming]
    telemetry_dropped: int
    realtime_factor: float
    realtime: RealtimeSetup
    missed_deadlines: int
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., clock: _Optional[_Union[ClockMode, str]] = ..., rate_groups: _Optional[_Iterable[_Union[RateGroupTiming, _Mapping]]] = ..., telemetry_dropped: _Optional[int] = ..., realtime_factor: _Optional[float] = ..., realtime: _Optional[_Union[RealtimeSetup, _Mapping]] = ..., missed_deadlines: _Optional[int] = ...) -> None: ...

class RealtimeSetup(_message.Message):
    __slots__ = ("requested", "scheduler_policy", "scheduler_priority", "memory_locked", "cpu_affinity", "cpu_pinned", "gc_mode", "spin_us", "fallback_reasons", "helper_threads_raised")
    REQUESTED_FIELD_NUMBER: _ClassVar[int]
    SCHEDULER_POLICY_FIELD_NUMBER: _ClassVar[int]
    SCHEDULER_PRIORITY_FIELD_NUMBER: _ClassVar[int]
    MEMORY_LOCKED_FIELD_NUMBER: _ClassVar[int]
    CPU_AFFINITY_FIELD_NUMBER: _ClassVar[int]
    CPU_PINNED_FIELD_NUMBER: _ClassVar[int]
    GC_MODE_FIELD_NUMBER: _ClassVar[int]
    SPIN_US_FIELD_NUMBER: _ClassVar[int]
    FALLBACK_REASONS_FIELD_NUMBER: _ClassVar[int]
    HELPER_THREADS_RAISED_FIELD_NUMBER: _ClassVar[int]
    requested: bool
    scheduler_policy: str
    scheduler_priority: int
    memory_locked: bool
    cpu_affinity: _containers.RepeatedScalarFieldContainer[int]
    cpu_pinned: bool
    gc_mode: str
    spin_us: float
    fallback_reasons: _containers.RepeatedScalarFieldContainer[str]
    helper_threads_raised: int
    def __init__(self, requested: _Optional[bool] = ..., scheduler_policy: _Optional[str] = ..., scheduler_priority: _Optional[int] = ..., memory_locked: _Optional[bool] = ..., cpu_affinity: _Optional[_Iterable[int]] = ..., cpu_pinned: _Optional[bool] = ..., gc_mode: _Optional[str] = ..., spin_us: _Optional[float] = ..., fallback_reasons: _Optional[_Iterable[str]] = ..., helper_threads_raised: _Optional[int] = ...) -> None: ...

class Event(_message.Message):
    __slots__ = ("sim_time_us", "seq", "severity", "source", "code", "text")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SEVERITY_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    CODE_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    severity: Severity
    source: str
    code: str
    text: str
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., severity: _Optional[_Union[Severity, str]] = ..., source: _Optional[str] = ..., code: _Optional[str] = ..., text: _Optional[str] = ...) -> None: ...

class LinkStats(_message.Message):
    __slots__ = ("sim_time_us", "seq", "endpoint", "connected", "signing", "rx_packets", "tx_packets", "dropped_malformed", "dropped_unsigned", "dropped_bad_signature", "dropped_replayed", "dropped_foreign", "dropped_duplicate", "resends", "timeouts")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    ENDPOINT_FIELD_NUMBER: _ClassVar[int]
    CONNECTED_FIELD_NUMBER: _ClassVar[int]
    SIGNING_FIELD_NUMBER: _ClassVar[int]
    RX_PACKETS_FIELD_NUMBER: _ClassVar[int]
    TX_PACKETS_FIELD_NUMBER: _ClassVar[int]
    DROPPED_MALFORMED_FIELD_NUMBER: _ClassVar[int]
    DROPPED_UNSIGNED_FIELD_NUMBER: _ClassVar[int]
    DROPPED_BAD_SIGNATURE_FIELD_NUMBER: _ClassVar[int]
    DROPPED_REPLAYED_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FOREIGN_FIELD_NUMBER: _ClassVar[int]
    DROPPED_DUPLICATE_FIELD_NUMBER: _ClassVar[int]
    RESENDS_FIELD_NUMBER: _ClassVar[int]
    TIMEOUTS_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    endpoint: str
    connected: bool
    signing: bool
    rx_packets: int
    tx_packets: int
    dropped_malformed: int
    dropped_unsigned: int
    dropped_bad_signature: int
    dropped_replayed: int
    dropped_foreign: int
    dropped_duplicate: int
    resends: int
    timeouts: int
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., endpoint: _Optional[str] = ..., connected: _Optional[bool] = ..., signing: _Optional[bool] = ..., rx_packets: _Optional[int] = ..., tx_packets: _Optional[int] = ..., dropped_malformed: _Optional[int] = ..., dropped_unsigned: _Optional[int] = ..., dropped_bad_signature: _Optional[int] = ..., dropped_replayed: _Optional[int] = ..., dropped_foreign: _Optional[int] = ..., dropped_duplicate: _Optional[int] = ..., resends: _Optional[int] = ..., timeouts: _Optional[int] = ...) -> None: ...

class Command(_message.Message):
    __slots__ = ("channel", "value", "mode", "adaptation", "apply_at_sim_time_us", "origin")
    CHANNEL_FIELD_NUMBER: _ClassVar[int]
    VALUE_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    ADAPTATION_FIELD_NUMBER: _ClassVar[int]
    APPLY_AT_SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_FIELD_NUMBER: _ClassVar[int]
    channel: str
    value: float
    mode: str
    adaptation: str
    apply_at_sim_time_us: int
    origin: str
    def __init__(self, channel: _Optional[str] = ..., value: _Optional[float] = ..., mode: _Optional[str] = ..., adaptation: _Optional[str] = ..., apply_at_sim_time_us: _Optional[int] = ..., origin: _Optional[str] = ...) -> None: ...

class CommandAck(_message.Message):
    __slots__ = ("sim_time_us", "seq", "accepted", "reason", "effective_sim_time_us", "command_id", "command")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    EFFECTIVE_SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    COMMAND_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    accepted: bool
    reason: str
    effective_sim_time_us: int
    command_id: int
    command: Command
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., accepted: _Optional[bool] = ..., reason: _Optional[str] = ..., effective_sim_time_us: _Optional[int] = ..., command_id: _Optional[int] = ..., command: _Optional[_Union[Command, _Mapping]] = ...) -> None: ...

class Status(_message.Message):
    __slots__ = ("sim_time_us", "seq", "process", "version", "mode", "failsafe", "adaptation_frozen", "az_cmd", "eta_cmd", "clock", "rate_hz", "link_up", "last_sensor_seq", "gain_table_id", "commands_accepted", "commands_rejected", "pending_commands", "uptime_s", "session", "realtime", "commands_cancelled")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    PROCESS_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    FAILSAFE_FIELD_NUMBER: _ClassVar[int]
    ADAPTATION_FROZEN_FIELD_NUMBER: _ClassVar[int]
    AZ_CMD_FIELD_NUMBER: _ClassVar[int]
    ETA_CMD_FIELD_NUMBER: _ClassVar[int]
    CLOCK_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    LINK_UP_FIELD_NUMBER: _ClassVar[int]
    LAST_SENSOR_SEQ_FIELD_NUMBER: _ClassVar[int]
    GAIN_TABLE_ID_FIELD_NUMBER: _ClassVar[int]
    COMMANDS_ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    COMMANDS_REJECTED_FIELD_NUMBER: _ClassVar[int]
    PENDING_COMMANDS_FIELD_NUMBER: _ClassVar[int]
    UPTIME_S_FIELD_NUMBER: _ClassVar[int]
    SESSION_FIELD_NUMBER: _ClassVar[int]
    REALTIME_FIELD_NUMBER: _ClassVar[int]
    COMMANDS_CANCELLED_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    process: str
    version: str
    mode: ControllerMode
    failsafe: bool
    adaptation_frozen: bool
    az_cmd: float
    eta_cmd: float
    clock: ClockMode
    rate_hz: float
    link_up: bool
    last_sensor_seq: int
    gain_table_id: str
    commands_accepted: int
    commands_rejected: int
    pending_commands: int
    uptime_s: float
    session: str
    realtime: RealtimeSetup
    commands_cancelled: int
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., process: _Optional[str] = ..., version: _Optional[str] = ..., mode: _Optional[_Union[ControllerMode, str]] = ..., failsafe: _Optional[bool] = ..., adaptation_frozen: _Optional[bool] = ..., az_cmd: _Optional[float] = ..., eta_cmd: _Optional[float] = ..., clock: _Optional[_Union[ClockMode, str]] = ..., rate_hz: _Optional[float] = ..., link_up: _Optional[bool] = ..., last_sensor_seq: _Optional[int] = ..., gain_table_id: _Optional[str] = ..., commands_accepted: _Optional[int] = ..., commands_rejected: _Optional[int] = ..., pending_commands: _Optional[int] = ..., uptime_s: _Optional[float] = ..., session: _Optional[str] = ..., realtime: _Optional[_Union[RealtimeSetup, _Mapping]] = ..., commands_cancelled: _Optional[int] = ...) -> None: ...

class PendingCommand(_message.Message):
    __slots__ = ("command_id", "effective_sim_time_us", "command")
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    EFFECTIVE_SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    COMMAND_FIELD_NUMBER: _ClassVar[int]
    command_id: int
    effective_sim_time_us: int
    command: Command
    def __init__(self, command_id: _Optional[int] = ..., effective_sim_time_us: _Optional[int] = ..., command: _Optional[_Union[Command, _Mapping]] = ...) -> None: ...

class PendingCommands(_message.Message):
    __slots__ = ("sim_time_us", "seq", "commands", "max_pending")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    COMMANDS_FIELD_NUMBER: _ClassVar[int]
    MAX_PENDING_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    commands: _containers.RepeatedCompositeFieldContainer[PendingCommand]
    max_pending: int
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., commands: _Optional[_Iterable[_Union[PendingCommand, _Mapping]]] = ..., max_pending: _Optional[int] = ...) -> None: ...

class CancelRequest(_message.Message):
    __slots__ = ("command_id", "all", "origin")
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    ALL_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_FIELD_NUMBER: _ClassVar[int]
    command_id: int
    all: bool
    origin: str
    def __init__(self, command_id: _Optional[int] = ..., all: _Optional[bool] = ..., origin: _Optional[str] = ...) -> None: ...

class CancelReply(_message.Message):
    __slots__ = ("sim_time_us", "seq", "accepted", "reason", "cancelled", "pending_commands", "request")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    CANCELLED_FIELD_NUMBER: _ClassVar[int]
    PENDING_COMMANDS_FIELD_NUMBER: _ClassVar[int]
    REQUEST_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    accepted: bool
    reason: str
    cancelled: _containers.RepeatedCompositeFieldContainer[PendingCommand]
    pending_commands: int
    request: CancelRequest
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., accepted: _Optional[bool] = ..., reason: _Optional[str] = ..., cancelled: _Optional[_Iterable[_Union[PendingCommand, _Mapping]]] = ..., pending_commands: _Optional[int] = ..., request: _Optional[_Union[CancelRequest, _Mapping]] = ...) -> None: ...

class CommandLimit(_message.Message):
    __slots__ = ("channel", "minimum", "maximum", "unit")
    CHANNEL_FIELD_NUMBER: _ClassVar[int]
    MINIMUM_FIELD_NUMBER: _ClassVar[int]
    MAXIMUM_FIELD_NUMBER: _ClassVar[int]
    UNIT_FIELD_NUMBER: _ClassVar[int]
    channel: str
    minimum: float
    maximum: float
    unit: str
    def __init__(self, channel: _Optional[str] = ..., minimum: _Optional[float] = ..., maximum: _Optional[float] = ..., unit: _Optional[str] = ...) -> None: ...

class FswConfig(_message.Message):
    __slots__ = ("sim_time_us", "seq", "version", "gain_table_sha256", "rate_hz", "control_period_us", "mode", "engine", "failsafe_periods", "az_cmd", "eta_cmd", "adaptation_override", "adaptation_json", "command_limits", "clock", "telemetry_rate_hz", "health_rate_hz", "link", "session")
    SIM_TIME_US_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    GAIN_TABLE_SHA256_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    CONTROL_PERIOD_US_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    ENGINE_FIELD_NUMBER: _ClassVar[int]
    FAILSAFE_PERIODS_FIELD_NUMBER: _ClassVar[int]
    AZ_CMD_FIELD_NUMBER: _ClassVar[int]
    ETA_CMD_FIELD_NUMBER: _ClassVar[int]
    ADAPTATION_OVERRIDE_FIELD_NUMBER: _ClassVar[int]
    ADAPTATION_JSON_FIELD_NUMBER: _ClassVar[int]
    COMMAND_LIMITS_FIELD_NUMBER: _ClassVar[int]
    CLOCK_FIELD_NUMBER: _ClassVar[int]
    TELEMETRY_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    HEALTH_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    LINK_FIELD_NUMBER: _ClassVar[int]
    SESSION_FIELD_NUMBER: _ClassVar[int]
    sim_time_us: int
    seq: int
    version: str
    gain_table_sha256: str
    rate_hz: float
    control_period_us: int
    mode: ControllerMode
    engine: str
    failsafe_periods: int
    az_cmd: float
    eta_cmd: float
    adaptation_override: _containers.RepeatedScalarFieldContainer[str]
    adaptation_json: str
    command_limits: _containers.RepeatedCompositeFieldContainer[CommandLimit]
    clock: ClockMode
    telemetry_rate_hz: float
    health_rate_hz: float
    link: str
    session: str
    def __init__(self, sim_time_us: _Optional[int] = ..., seq: _Optional[int] = ..., version: _Optional[str] = ..., gain_table_sha256: _Optional[str] = ..., rate_hz: _Optional[float] = ..., control_period_us: _Optional[int] = ..., mode: _Optional[_Union[ControllerMode, str]] = ..., engine: _Optional[str] = ..., failsafe_periods: _Optional[int] = ..., az_cmd: _Optional[float] = ..., eta_cmd: _Optional[float] = ..., adaptation_override: _Optional[_Iterable[str]] = ..., adaptation_json: _Optional[str] = ..., command_limits: _Optional[_Iterable[_Union[CommandLimit, _Mapping]]] = ..., clock: _Optional[_Union[ClockMode, str]] = ..., telemetry_rate_hz: _Optional[float] = ..., health_rate_hz: _Optional[float] = ..., link: _Optional[str] = ..., session: _Optional[str] = ...) -> None: ...
