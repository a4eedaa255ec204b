"""Wire protocol v1: key expressions and messages (see docs/protocol.md), one module per message family.

Every key is built in :mod:`.names` from names that passed :func:`validate_name`.
Messages are msgpack maps with a ``v`` field, described by frozen msgspec
structs whose annotations are the rules for building and decoding alike
(:mod:`.codec`). Capture requests come from robots we do not control, so
:func:`decode_capture_request` is strict: any defect, an unknown field
included, is an :class:`~luvd.errors.InvalidRequest` naming the field.
Messages the daemon side publishes are lenient about *unknown* fields (a
publisher may add optional ones without a version bump) but strict about
known ones: a defect is a :class:`ProtocolError`. Only :mod:`.images` uses
OpenCV, and only for PNG, so a robot's client runs without it.
"""

# ruff: noqa: F401, I001 - the face re-exports its modules' public names, a module to a line or two
from luvd.protocol.codec import MAX_IMAGE_SIDE, MAX_META_DEPTH, PROTOCOL_VERSION, REQUEST_ID_RE, ProtocolError
from luvd.protocol.names import (
    capture_key,
    capture_selector,
    daemon_token_key,
    label_key,
    labels_selector,
    live_key,
    live_selector,
    pair_key,
)
from luvd.protocol.names import (
    pairs_selector,
    parse_capture_key,
    parse_label_key,
    parse_pair_key,
    parse_worker_token_key,
    pred_key,
    pred_quality_key,
)
from luvd.protocol.names import pred_quality_selector, pred_selector, status_key, validate_name, worker_status_key
from luvd.protocol.names import worker_status_selector, worker_token_key, worker_tokens_selector
from luvd.protocol.request import MAX_CAMERAS, MAX_DEADLINE_MS, MAX_META_BYTES, MAX_REQUEST_BYTES, CaptureRequest
from luvd.protocol.request import decode_capture_request
from luvd.protocol.replies import TIMING_KEYS, CaptureReply, ErrorReply, decode_reply
from luvd.protocol.images import (
    IMAGE_DTYPES,
    IMAGE_ENCODINGS,
    MAX_IMAGE_BYTES,
    EncodedImage,
    Image,
    decode_image,
    encode_image,
    pixels,
)
from luvd.protocol.pairs import LIGHT_ROLES, VERIFY_KEYS, CameraShot, PairMessage
from luvd.protocol.live import LiveFrame
from luvd.protocol.status import STATUS_STATES, CameraStatus, LightStatus, QueueStatus, RetentionStatus, Status
from luvd.protocol.status import StatusState
from luvd.protocol.labels import HDR_METHODS, LABEL_KINDS, CameraLabels, ClassLabels, LabelMessage
from luvd.protocol.workers import DISK_STATES, DROP_REASONS, LABELLER_KIND, LABELLER_STATES, MAX_GAP_RANGES, STORE_KIND
from luvd.protocol.workers import STORE_STATES, DiskState, LabellerState, LabellerStatus, StoreState, StoreStatus
from luvd.protocol.infer import InferState, PredTask
from luvd.protocol.infer import (
    INFER_KIND,
    INFER_STATES,
    MAX_PRED_KEYPOINTS,
    PRED_TASKS,
    InferStatus,
    PredClass,
    PredMessage,
)
from luvd.protocol.infer import PredQuality
