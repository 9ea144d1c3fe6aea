"""The public API of fastsmartway: the one list of it (``docs/architecture.md``).

Type checkers read this stub; at run time ``__init__.py`` reads it to know
which module each lazily imported name lives in, so a name is written here and
nowhere else (``_EAGER`` in ``__init__.py`` says which modules load with the
package).
"""

from ._version import __version__ as __version__
from ._warmup import (
    warmup as warmup,
)
from .actions import (
    ACTION_OPTIONS as ACTION_OPTIONS,
    ActionOption as ActionOption,
)
from .agent import (
    AgentConfig as AgentConfig,
    Clamp as Clamp,
    Failure as Failure,
    State as State,
    Transition as Transition,
    transition as transition,
)
from .camera import (
    Intrinsics as Intrinsics,
    View as View,
    wrap_deg as wrap_deg,
)
from .chat import (
    ImagePart as ImagePart,
    Message as Message,
    Prompt as Prompt,
    TextPart as TextPart,
)
from .clearance import (
    CorridorLimit as CorridorLimit,
    GuardDecision as GuardDecision,
    MotionGuard as MotionGuard,
    ObstacleScan as ObstacleScan,
    corridor_clearance as corridor_clearance,
    scan_obstacles as scan_obstacles,
)
from .client import (
    OpenAIChat as OpenAIChat,
    RetryPolicy as RetryPolicy,
)
from .decisions import (
    DisambiguationDecision as DisambiguationDecision,
    InitialDecision as InitialDecision,
    StepDecision as StepDecision,
    Subgoal as Subgoal,
    UpdatedHistory as UpdatedHistory,
    disambiguation_schema as disambiguation_schema,
    initial_schema as initial_schema,
    parse_disambiguation as parse_disambiguation,
    parse_initial as parse_initial,
    parse_step as parse_step,
    step_schema as step_schema,
)
from .describe import (
    ColumnScan as ColumnScan,
    DescriberConfig as DescriberConfig,
    Direction as Direction,
    SpatialDescription as SpatialDescription,
    column_distances as column_distances,
    describe_frontal as describe_frontal,
    describe_panorama as describe_panorama,
    direction_label as direction_label,
    spatial_sentence as spatial_sentence,
)
from .episode import (
    Episode as Episode,
)
from .errors import (
    AuthenticationError as AuthenticationError,
    BadResponseError as BadResponseError,
    CapReachedError as CapReachedError,
    DatasetError as DatasetError,
    DecisionParseError as DecisionParseError,
    DecisionTimeoutError as DecisionTimeoutError,
    FastSmartWayError as FastSmartWayError,
    InvalidInputError as InvalidInputError,
    MLLMConnectionError as MLLMConnectionError,
    MLLMError as MLLMError,
    MLLMTimeoutError as MLLMTimeoutError,
    NavigationError as NavigationError,
    RateLimitError as RateLimitError,
    RecordingError as RecordingError,
    ReplayMissError as ReplayMissError,
    RequestRejectedError as RequestRejectedError,
    RetriesExhaustedError as RetriesExhaustedError,
    RobotError as RobotError,
    ServerError as ServerError,
    SimulatorError as SimulatorError,
    TemplateError as TemplateError,
    TraceError as TraceError,
)
from .eval import (
    Environment as Environment,
    EpisodeRow as EpisodeRow,
    Report as Report,
    evaluate as evaluate,
    load_r2r_ce as load_r2r_ce,
    run_episode as run_episode,
)
from .images import (
    encode_jpeg as encode_jpeg,
)
from .navigator import (
    Navigator as Navigator,
)
from .phases import (
    Phase as Phase,
    ReplyRules as ReplyRules,
    reply_keys as reply_keys,
)
from .protocols import (
    MLLM as MLLM,
    Command as Command,
    Completion as Completion,
    CompletionStream as CompletionStream,
    Interruptible as Interruptible,
    MotionResult as MotionResult,
    Move as Move,
    NoTagger as NoTagger,
    Pose as Pose,
    PoseReporter as PoseReporter,
    Robot as Robot,
    Sensor as Sensor,
    Stop as Stop,
    StreamingMLLM as StreamingMLLM,
    Tagger as Tagger,
    Usage as Usage,
)
from .reader import (
    ReplyReader as ReplyReader,
)
from .records import (
    EpisodeResult as EpisodeResult,
    StageTimings as StageTimings,
    StepRecord as StepRecord,
    StreamTimings as StreamTimings,
    Trace as Trace,
    TraceWriter as TraceWriter,
    read_trace as read_trace,
)
from .render import (
    DisambiguationContext as DisambiguationContext,
    InitialContext as InitialContext,
    Observation as Observation,
    PromptLibrary as PromptLibrary,
    StepContext as StepContext,
    TaggingContext as TaggingContext,
    reask as reask,
)
from .replay import (
    RecordingMLLM as RecordingMLLM,
    ReplayMLLM as ReplayMLLM,
)
from .scheduling import (
    Scheduling as Scheduling,
)
from .tagger import (
    MLLMTagger as MLLMTagger,
)
