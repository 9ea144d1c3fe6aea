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
from .agent import (
    AgentConfig as AgentConfig,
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
    GuardDecision as GuardDecision,
    MotionGuard as MotionGuard,
    ObstacleScan as ObstacleScan,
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
)
from .describe import (
    ColumnScan as ColumnScan,
    DescriberConfig as DescriberConfig,
    Direction as Direction,
    SpatialDescription as SpatialDescription,
    column_distances as column_distances,
    describe_frontal as describe_frontal,
    describe_panorama as describe_panorama,
)
from .episode import (
    Episode as Episode,
)
from .errors import (
    AuthenticationError as AuthenticationError,
    BadResponseError as BadResponseError,
    DecisionParseError as DecisionParseError,
    DecisionTimeoutError as DecisionTimeoutError,
    FastSmartWayError as FastSmartWayError,
    InvalidInputError as InvalidInputError,
    MLLMConnectionError as MLLMConnectionError,
    MLLMError as MLLMError,
    MLLMTimeoutError as MLLMTimeoutError,
    NavigationError as NavigationError,
    RateLimitError as RateLimitError,
    RequestRejectedError as RequestRejectedError,
    RetriesExhaustedError as RetriesExhaustedError,
    RobotError as RobotError,
    ServerError as ServerError,
    SimulatorError as SimulatorError,
    TemplateError as TemplateError,
    TraceError as TraceError,
)
from .images import (
    encode_jpeg as encode_jpeg,
)
from .navigator import (
    Navigator as Navigator,
)
from .phases import (
    Phase as Phase,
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
from .records import (
    EpisodeResult as EpisodeResult,
    StageTimings as StageTimings,
    StepRecord as StepRecord,
    read_trace as read_trace,
)
from .render import (
    PromptLibrary as PromptLibrary,
)
from .scheduling import (
    Scheduling as Scheduling,
)
from .tagger import (
    MLLMTagger as MLLMTagger,
)
