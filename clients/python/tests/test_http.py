import pytest

from cutpose_client import Camera, CutposeError, FrameError, HttpClient, load_frame
from cutpose_client.cli import main


def test_cut_poses_over_http(http_url, frame_files):
    client = HttpClient(http_url)
    assert client.ready()
    result = client.cut_poses(load_frame(*frame_files))
    assert result["pipeline"] == "tomato"
    (target,) = result["targets"]
    assert target["class"] == "tomato"
    pose = target["cut_pose"]
    assert pose is not None, target["reason"]
    assert len(pose["quaternion"]) == 4
    assert 0.3 < pose["position"][2] < 0.6


def test_models_listing(http_url):
    models = HttpClient(http_url).models()
    assert models["ort"]["version"].startswith("1.31")
    assert {"tomato-det", "pedicel-kpt"} <= {m["name"] for m in models["models"]}


def test_server_errors_become_exceptions(http_url, frame_files):
    frame = load_frame(*frame_files)
    with pytest.raises(CutposeError) as e:
        HttpClient(http_url).cut_poses(frame, detector="no-such-model")
    assert e.value.status == 404 and e.value.kind == "not_found"


def test_client_side_checks(tmp_path, frame_files):
    rgb, _, camera = frame_files
    eight_bit = tmp_path / "depth8.png"
    eight_bit.write_bytes(rgb.read_bytes())  # an 8-bit RGB PNG posing as depth
    with pytest.raises(FrameError, match="16-bit"):
        load_frame(rgb, eight_bit, camera)
    with pytest.raises(FrameError):
        Camera(fx=float("nan"), fy=1.0, cx=0.0, cy=0.0)


def test_cli_prints_the_cut_pose(http_url, frame_files, capsys):
    assert main([*map(str, frame_files), "--url", http_url]) == 0
    out = capsys.readouterr().out
    assert "cut at" in out and "yaw" in out
