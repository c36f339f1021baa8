"""tritonclient against cutpose: run by the `tritonclient_talks_to_both_servers` test with
the HTTP and gRPC ports of a server over the fake engine and the path of cutpose's encoded
descriptor set. Needs `tritonclient[grpc,http]` and numpy.

usage: tritonclient_check.py HTTP_PORT GRPC_PORT DESCRIPTOR_SET
"""

import sys

import numpy as np
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient
from google.protobuf import descriptor_pb2
from tritonclient.grpc import service_pb2
from tritonclient.utils import InferenceServerException

# The messages cutpose serves, whose wire format must match Triton's.
MESSAGES = [
    "ServerLiveRequest", "ServerLiveResponse", "ServerReadyRequest", "ServerReadyResponse",
    "ModelReadyRequest", "ModelReadyResponse", "ServerMetadataRequest", "ServerMetadataResponse",
    "ModelMetadataRequest", "ModelMetadataResponse", "InferParameter", "InferTensorContents",
    "ModelInferRequest", "ModelInferResponse",
]


def check_wire_format(descriptor_path):
    """Every field of cutpose's `inference` messages has Triton's number, type and label."""
    fds = descriptor_pb2.FileDescriptorSet()
    with open(descriptor_path, "rb") as f:
        fds.ParseFromString(f.read())
    ours = {}

    def walk(prefix, messages):
        for m in messages:
            ours[prefix + m.name] = m
            walk(prefix + m.name + ".", m.nested_type)

    for file in fds.file:
        if file.package == "inference":
            walk("", file.message_type)
    checked, extra = 0, []
    for name in MESSAGES:
        theirs = service_pb2.DESCRIPTOR.message_types_by_name[name]
        stack = [(name, theirs)]
        while stack:
            full, desc = stack.pop()
            mine = ours.get(full)
            assert mine is not None, f"cutpose lacks message {full}"
            mine_fields = {f.name: f for f in mine.field}
            for field in desc.fields:
                m = mine_fields.get(field.name)
                if m is None:
                    # Triton-only extras (e.g. newer fields) are fine as long as we don't clash.
                    assert field.number not in {f.number for f in mine.field}, f"{full}.{field.name}"
                    extra.append(f"{full}.{field.name}")
                    continue
                assert m.number == field.number, f"{full}.{field.name}: {m.number} vs {field.number}"
                assert m.type == field.type, f"{full}.{field.name}: type {m.type} vs {field.type}"
                assert m.label == field.label, f"{full}.{field.name}: label"
                checked += 1
            for nested in desc.nested_types:
                if not nested.GetOptions().map_entry:
                    stack.append((full + "." + nested.name, nested))
    print(f"wire format: {checked} fields match Triton's grpc_service.proto; Triton-only: {extra or 'none'}")


def check_http(port):
    c = httpclient.InferenceServerClient(url=f"127.0.0.1:{port}")
    assert c.is_server_live() and c.is_server_ready()
    assert c.is_model_ready("double") and not c.is_model_ready("nope")
    meta = c.get_server_metadata()
    assert meta["name"] == "cutpose" and "binary_tensor_data" in meta["extensions"], meta
    meta = c.get_model_metadata("double")
    assert meta["inputs"][0] == {"name": "x", "datatype": "FP32", "shape": [-1, 3]}, meta
    assert c.get_model_metadata("double", model_version="1")["versions"] == ["1"]

    x = np.array([[1, 2, 3], [4.5, 5, -6]], dtype=np.float32)
    k = np.array([2], dtype=np.int32)
    for x_binary, k_binary in [(True, True), (False, False), (True, False)]:
        ix = httpclient.InferInput("x", [2, 3], "FP32")
        ix.set_data_from_numpy(x, binary_data=x_binary)
        ik = httpclient.InferInput("k", [1], "INT32")
        ik.set_data_from_numpy(k, binary_data=k_binary)
        # No outputs listed: tritonclient asks for every output in binary.
        r = c.infer("double", [ix, ik], request_id="h1")
        assert r.get_response()["id"] == "h1"
        np.testing.assert_array_equal(r.as_numpy("y"), 2 * x + 1)
        np.testing.assert_array_equal(r.as_numpy("argmax"), np.array([2, 1], dtype=np.int64))
        assert r.as_numpy("argmax").dtype == np.int64
        # Outputs listed, one in JSON, one in binary.
        outs = [httpclient.InferRequestedOutput("argmax", binary_data=False),
                httpclient.InferRequestedOutput("y", binary_data=True)]
        r = c.infer("double", [ix, ik], outputs=outs, model_version="1")
        np.testing.assert_array_equal(r.as_numpy("argmax"), np.array([2, 1]))
        np.testing.assert_array_equal(r.as_numpy("y"), 2 * x + 1)

    # The fake detector, a real-size image in binary.
    image = httpclient.InferInput("images", [1, 3, 320, 320], "FP32")
    image.set_data_from_numpy(np.full((1, 3, 320, 320), 0.5, dtype=np.float32))
    out = c.infer("det", [image]).as_numpy("output0")
    assert out.shape == (1, 5, 4), out.shape
    np.testing.assert_allclose(out[0, :, 0], [160, 150, 60, 120, 0.9], rtol=1e-6)

    bad = httpclient.InferInput("x", [2, 3], "FP16")
    bad.set_data_from_numpy(x.astype(np.float16))
    try:
        c.infer("double", [bad, ik])
        raise AssertionError("FP16 was accepted")
    except InferenceServerException as e:
        assert "FP16" in e.message(), e.message()
    try:
        c.get_model_metadata("nope")
        raise AssertionError("unknown model had metadata")
    except InferenceServerException as e:
        assert "nope" in e.message(), e.message()
    print("http: health, metadata, JSON and binary inference, errors: ok")


def check_grpc(port):
    c = grpcclient.InferenceServerClient(url=f"127.0.0.1:{port}")
    assert c.is_server_live() and c.is_server_ready()
    assert c.is_model_ready("double")
    meta = c.get_server_metadata()
    assert meta.name == "cutpose", meta
    meta = c.get_model_metadata("double", as_json=True)
    assert meta["platform"] == "onnxruntime_onnx", meta
    assert meta["inputs"][0]["shape"] == ["-1", "3"], meta

    x = np.array([[1, 2, 3], [4.5, 5, -6]], dtype=np.float32)
    ix = grpcclient.InferInput("x", [2, 3], "FP32")
    ix.set_data_from_numpy(x)
    ik = grpcclient.InferInput("k", [1], "INT32")
    ik.set_data_from_numpy(np.array([2], dtype=np.int32))
    r = c.infer("double", [ix, ik], request_id="g1")
    assert r.get_response().id == "g1"
    np.testing.assert_array_equal(r.as_numpy("y"), 2 * x + 1)
    np.testing.assert_array_equal(r.as_numpy("argmax"), np.array([2, 1]))
    r = c.infer("double", [ix, ik], outputs=[grpcclient.InferRequestedOutput("argmax")])
    assert r.as_numpy("y") is None
    np.testing.assert_array_equal(r.as_numpy("argmax"), np.array([2, 1]))

    image = grpcclient.InferInput("images", [1, 3, 320, 320], "FP32")
    image.set_data_from_numpy(np.zeros((1, 3, 320, 320), dtype=np.float32))
    out = c.infer("det", [image]).as_numpy("output0")
    np.testing.assert_allclose(out[0, :, 0], [160, 150, 60, 120, 0.9], rtol=1e-6)

    wrong = grpcclient.InferInput("x", [2, 2], "FP32")
    wrong.set_data_from_numpy(np.zeros((2, 2), dtype=np.float32))
    try:
        c.infer("double", [wrong, ik])
        raise AssertionError("a wrong shape was accepted")
    except InferenceServerException as e:
        assert e.status() == "StatusCode.INVALID_ARGUMENT", e.status()
    try:
        c.infer("nope", [ix, ik])
        raise AssertionError("an unknown model ran")
    except InferenceServerException as e:
        assert e.status() == "StatusCode.NOT_FOUND", e.status()
    print("grpc: health, metadata, raw inference, errors: ok")


if __name__ == "__main__":
    http_port, grpc_port, descriptor = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    check_wire_format(descriptor)
    check_http(http_port)
    check_grpc(grpc_port)
