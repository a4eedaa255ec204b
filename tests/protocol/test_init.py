"""The package's face: every name the single-module protocol had, and an import that needs no OpenCV."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import luvd.protocol

#: The public names of luvd.protocol before it became a package; callers import them from the face.
NAMES = """
    PROTOCOL_VERSION MAX_REQUEST_BYTES MAX_META_BYTES MAX_DEADLINE_MS MAX_META_DEPTH MAX_CAMERAS MAX_IMAGE_SIDE
    MAX_IMAGE_BYTES IMAGE_ENCODINGS IMAGE_DTYPES STATUS_STATES LIGHT_ROLES TIMING_KEYS VERIFY_KEYS ProtocolError
    validate_name capture_key pair_key pairs_selector live_key live_selector status_key daemon_token_key label_key
    pred_key worker_token_key labels_selector worker_tokens_selector worker_status_key worker_status_selector
    parse_pair_key parse_label_key parse_worker_token_key CaptureRequest decode_capture_request CaptureReply
    ErrorReply decode_reply EncodedImage Image encode_image decode_image CameraShot PairMessage LiveFrame
    QueueStatus LightStatus CameraStatus RetentionStatus Status LABEL_KINDS HDR_METHODS LABELLER_KIND
    LABELLER_STATES DROP_REASONS ClassLabels CameraLabels LabelMessage LabellerStatus STORE_KIND STORE_STATES
    DISK_STATES MAX_GAP_RANGES StoreStatus INFER_KIND INFER_STATES PRED_TASKS MAX_PRED_KEYPOINTS pred_selector
    pred_quality_key pred_quality_selector PredClass PredMessage PredQuality InferStatus
""".split()


def test_the_face_keeps_every_public_name() -> None:
    assert [name for name in NAMES if not hasattr(luvd.protocol, name)] == []


def test_the_protocol_and_the_robot_client_need_no_opencv() -> None:
    script = textwrap.dedent(
        """
        import sys
        sys.modules["cv2"] = None  # any import of cv2 now fails
        from luvd import protocol
        import clients.robot

        request = protocol.CaptureRequest(robot="arm-1", request_id="r1", cameras=["cam0"], meta={"k": [1, 2.5]})
        assert protocol.decode_capture_request(request.encode(), max_meta_bytes=4096, max_deadline_ms=1000) == request
        reply = protocol.CaptureReply(
            request_id="r1", robot="arm-1", pair_id="0" * 32, seq=7, key=protocol.pair_key("lab", "arm-1", 7),
            cameras=["cam0"], timings=dict.fromkeys(protocol.TIMING_KEYS, 1.0),
        )
        assert protocol.decode_reply(reply.encode()) == reply
        error = protocol.ErrorReply(request_id="r1", code="SCENE_MOVED", message="keep still")
        assert protocol.decode_reply(error.encode()) == error
        assert "cv2" not in [m for m in sys.modules if sys.modules[m] is not None]
        print("ok")
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"
