#!/usr/bin/env bash
# Generates the Python gRPC stubs of cutpose.v1 from proto/ into cutpose_client/_proto/.
# (The KServe protos are not generated: tritonclient ships its own `inference` stubs, and two
# copies of them cannot live in one Python process.)
set -euo pipefail
cd "$(dirname "$0")/../.."
out=clients/python/cutpose_client/_proto
.venv/bin/python -m grpc_tools.protoc -I proto --python_out="$out" --grpc_python_out="$out" proto/cutpose/v1/cutpose.proto
