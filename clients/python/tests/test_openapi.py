"""The OpenAPI document at /openapi.json describes what the server does: schemathesis
generates requests from it (valid and invalid, for every operation) against the live
server, and every answer must match the document (status, content type, headers, body
schema) and never be a 5xx."""

import json
import subprocess
import sys
import urllib.request

# Checks that hold for any request. Not `positive_data_acceptance`: a schema-valid
# multipart body still holds random bytes where a PNG goes, which is rightly a 400.
CHECKS = ",".join([
    "not_a_server_error",
    "status_code_conformance",
    "content_type_conformance",
    "response_headers_conformance",
    "response_schema_conformance",
])


def test_the_document_is_openapi_3_and_lists_the_routes(http_url):
    with urllib.request.urlopen(f"{http_url}/openapi.json") as r:
        doc = json.load(r)
    assert doc["openapi"].startswith("3.")
    for path in ["/v1/cut-poses", "/v1/models", "/health/live", "/health/ready", "/metrics",
                 "/v2/models/{name}/infer", "/v2/models/{name}/versions/{version}/infer"]:
        assert path in doc["paths"], path


def test_schemathesis_finds_no_answer_off_the_schema(http_url, tmp_path):
    cmd = [
        sys.executable, "-m", "schemathesis.cli", "run", f"{http_url}/openapi.json",
        "--checks", CHECKS,
        "--phases", "examples,coverage,fuzzing",
        "--max-examples", "40",
        "--seed", "17",
        # One worker: CPython 3.11 can fail compiling in two threads at once ("AST constructor
        # recursion depth mismatch"), a runtime error in the tool, not a finding.
        "--workers", "1",
        "--request-timeout", "30",
        "--suppress-health-check", "all",
        "--generation-database", "none",
        "--no-color",
        "--report", "junit", "--report-dir", str(tmp_path),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-30000:] + r.stderr[-5000:]
