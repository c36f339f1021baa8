import pytest

from cutpose_client import CutposeError, HttpClient, load_frame
from cutpose_client.grpc import GrpcClient


def test_grpc_and_http_give_the_same_answer(http_url, grpc_addr, frame_files):
    frame = load_frame(*frame_files)
    over_http = HttpClient(http_url).cut_poses(frame)
    over_grpc = GrpcClient(grpc_addr).cut_poses(frame)
    (h,) = over_http["targets"]
    (g,) = over_grpc["targets"]
    assert g["class"] == h["class"]
    for key in ("position", "quaternion", "direction"):
        assert g["cut_pose"][key] == pytest.approx(h["cut_pose"][key], abs=1e-9)
    assert g["bbox"] == pytest.approx(h["bbox"])


def test_stream_is_in_order_with_a_stable_track(grpc_addr, frame_files):
    frames = []
    for i in range(6):
        f = load_frame(*frame_files)
        f.timestamp_s = 100.0 + i / 30
        frames.append(f)
    results = list(GrpcClient(grpc_addr).stream(frames))
    assert [int(r.get("frame_id", 0)) for r in results] == list(range(6))
    ids = {r["response"]["targets"][0]["track"]["track_id"] for r in results}
    assert len(ids) == 1


def test_grpc_errors_are_exceptions(grpc_addr, frame_files):
    frame = load_frame(*frame_files)
    with pytest.raises(CutposeError) as e:
        GrpcClient(grpc_addr).cut_poses(frame, detector="no-such-model")
    assert e.value.status == 404


def test_models_over_grpc(grpc_addr):
    models = GrpcClient(grpc_addr).models()
    assert any(m["name"] == "tomato-det" for m in models["models"])
