"""Wire protocol v1: key expressions and messages (see docs/protocol.md).

Everything the daemon and its clients exchange goes through this package,
so that one set of rules decides what is valid on the bus. Each message
family has its module; this face holds every public name, so that callers
import ``luvd.protocol`` and never a module of it.

* Names (rig, robot, camera) become parts of Zenoh key expressions, and
  every key is built in :mod:`.names` from names that passed
  :func:`validate_name`.
* Messages are msgpack maps with a ``v`` field, described by msgspec
  ``Struct`` types (frozen, like the messages they are). Capture requests
  come from robots we do not control, so :func:`decode_capture_request` is
  strict: any defect, an unknown field included, is an
  :class:`~luvd.errors.InvalidRequest` with a reason that names the field.
  Messages the daemon publishes are decoded leniently about *unknown*
  fields (the daemon may add optional fields without a version bump) but
  strictly about known ones, and a defect there is a :class:`ProtocolError`.
* Construction checks content (names, ids, ranges), from the same
  annotations msgspec checks while decoding (:mod:`.codec`), so both paths
  share one set of rules. Constructing a request raises
  :class:`~luvd.errors.InvalidRequest`; constructing a daemon message with
  bad content raises :class:`ProtocolError`.
* Only :mod:`.images` uses OpenCV, and only for PNG: importing the protocol
  (a robot's client does) needs no OpenCV.
"""

# ruff: noqa: F401 - this face re-exports the names of its modules
from .codec import MAX_IMAGE_SIDE, MAX_META_DEPTH, PROTOCOL_VERSION, ProtocolError
from .images import IMAGE_DTYPES, IMAGE_ENCODINGS, MAX_IMAGE_BYTES, EncodedImage, Image, decode_image, encode_image
from .infer import (
    INFER_KIND,
    INFER_STATES,
    MAX_PRED_KEYPOINTS,
    PRED_TASKS,
    InferStatus,
    PredClass,
    PredMessage,
    PredQuality,
)
from .labels import HDR_METHODS, LABEL_KINDS, CameraLabels, ClassLabels, LabelMessage
from .live import LiveFrame
from .names import (
    capture_key,
    daemon_token_key,
    label_key,
    labels_selector,
    live_key,
    live_selector,
    pair_key,
    pairs_selector,
    parse_label_key,
    parse_pair_key,
    parse_worker_token_key,
    pred_key,
    pred_quality_key,
    pred_quality_selector,
    pred_selector,
    status_key,
    validate_name,
    worker_status_key,
    worker_status_selector,
    worker_token_key,
    worker_tokens_selector,
)
from .pairs import LIGHT_ROLES, VERIFY_KEYS, CameraShot, PairMessage
from .replies import TIMING_KEYS, CaptureReply, ErrorReply, decode_reply
from .request import (
    MAX_CAMERAS,
    MAX_DEADLINE_MS,
    MAX_META_BYTES,
    MAX_REQUEST_BYTES,
    CaptureRequest,
    decode_capture_request,
)
from .status import STATUS_STATES, CameraStatus, LightStatus, QueueStatus, RetentionStatus, Status
from .workers import (
    DISK_STATES,
    DROP_REASONS,
    LABELLER_KIND,
    LABELLER_STATES,
    MAX_GAP_RANGES,
    STORE_KIND,
    STORE_STATES,
    LabellerStatus,
    StoreStatus,
)
