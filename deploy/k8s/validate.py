#!/usr/bin/env python3
"""Offline checks of deploy/k8s (run by scripts/test; needs .venv's kubernetes-validate and
Debian's promtool).

1. Every document of deploy/k8s/*.yaml: core kinds against Kubernetes' own OpenAPI schemas
   (PyPI kubernetes-validate, strict: unknown fields are errors); the custom resources
   (PrometheusRule, ServiceMonitor, ServingRuntime, InferenceService) against the minimal
   structural schemas in schemas/crds.json (what they do not cover: see its $comment).
2. The manifests agree with each other and with the code: selectors match the pod labels,
   named ports exist, probe paths are routes of the server, the drain (preStop sleep +
   --shutdown-grace-s) fits in terminationGracePeriodSeconds, each Indexed Job's shard count
   (score and phenotype) matches its completions and its merge Job's shard list, every cutpose_* series named in
   the rules, the HPA, the adapter rule and the dashboard is one server/cutpose/src/metrics.rs
   registers.
3. promtool: `check rules` on the PrometheusRule's groups and on every dashboard query (as
   recording rules), and `test rules` with tests/alerts_test.yaml.
4. Self-test: a manifest broken on purpose (grace period shorter than the drain, an unknown
   field, a merge Job missing a shard) is refused, so the checks above can fail.
"""

import copy
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import jsonschema
import kubernetes_validate
import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
K8S_VERSION = "1.33.0"
CRD_KINDS = json.loads((HERE / "schemas" / "crds.json").read_text())


def documents():
    """(file name, document) for every YAML document of deploy/k8s/*.yaml."""
    for path in sorted(HERE.glob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            if doc:
                yield path.name, doc


def schema_errors(doc):
    """Why `doc` does not match its kind's schema (empty when it does)."""
    key = f"{doc.get('apiVersion')}/{doc.get('kind')}"
    if key in CRD_KINDS["kinds"]:
        schema = dict(CRD_KINDS["kinds"][key], **{"$defs": CRD_KINDS["$defs"]})
        return [e.message for e in jsonschema.Draft202012Validator(schema).iter_errors(doc)]
    try:
        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)
    except kubernetes_validate.ValidationError as e:
        return [str(e.message)]
    except kubernetes_validate.SchemaNotFoundError:
        return [f"no schema for {key} (add one to schemas/crds.json)"]
    return []


def known_metrics():
    """Series names metrics.rs registers (histograms with their _bucket/_sum/_count)."""
    text = (ROOT / "server/cutpose/src/metrics.rs").read_text()
    names = set(re.findall(r'"(cutpose_[a-z0-9_]+)"', text))
    for h in re.findall(r'HistogramOpts::new\(\s*"(cutpose_[a-z0-9_]+)"', text):
        names |= {h, h + "_bucket", h + "_sum", h + "_count"}
    return names


def by_kind(docs, kind):
    return [d for _, d in docs if d["kind"] == kind]


def seconds(text):
    return float(text)


def drain_errors(dep):
    """The drain fits in terminationGracePeriodSeconds."""
    pod = dep["spec"]["template"]["spec"]
    errors = []
    for c in pod["containers"]:
        grace = next((seconds(a.split("=", 1)[1]) for a in c.get("args", []) if a.startswith("--shutdown-grace-s=")), 10.0)
        stop = c.get("lifecycle", {}).get("preStop", {}).get("exec", {}).get("command", [])
        sleep = seconds(stop[-1]) if stop and stop[0].endswith("sleep") else 0.0
        period = pod.get("terminationGracePeriodSeconds", 30)
        if sleep + grace >= period:
            errors.append(
                f"{dep['metadata']['name']}/{c['name']}: preStop {sleep:g} s + --shutdown-grace-s {grace:g} s "
                f">= terminationGracePeriodSeconds {period}"
            )
    return errors


def consistency_errors(docs):
    errors = []
    routes = (ROOT / "server/cutpose/src/http/mod.rs").read_text()
    deployments = {d["metadata"]["name"]: d for d in by_kind(docs, "Deployment")}
    claims = {d["metadata"]["name"] for d in by_kind(docs, "PersistentVolumeClaim")}
    for dep in deployments.values():
        errors += drain_errors(dep)
        pod = dep["spec"]["template"]
        labels = pod["metadata"]["labels"]
        if dep["spec"]["selector"]["matchLabels"].items() - labels.items():
            errors.append(f"deployment {dep['metadata']['name']}: selector does not match its pods")
        for c in pod["spec"]["containers"]:
            ports = {p["name"] for p in c.get("ports", [])}
            for probe in ("startupProbe", "livenessProbe", "readinessProbe"):
                get = c.get(probe, {}).get("httpGet")
                if get and (get["port"] not in ports or f'"{get["path"]}"' not in routes):
                    errors.append(f"{c['name']}.{probe}: {get['path']} on {get['port']} is not a served route/port")
    for kind in ("Service", "PodDisruptionBudget"):
        for s in by_kind(docs, kind):
            sel = s["spec"]["selector"]
            sel = sel.get("matchLabels", sel)
            targets = [d for d in deployments.values() if not sel.items() - d["spec"]["template"]["metadata"]["labels"].items()]
            if not targets:
                errors.append(f"{kind} {s['metadata']['name']}: selects no deployment's pods")
            for p in s["spec"].get("ports", []):
                names = {q["name"] for d in targets for c in d["spec"]["template"]["spec"]["containers"] for q in c.get("ports", [])}
                if p["targetPort"] not in names:
                    errors.append(f"service port {p['name']}: targetPort {p['targetPort']} is no container port")
    for hpa in by_kind(docs, "HorizontalPodAutoscaler"):
        if hpa["spec"]["scaleTargetRef"]["name"] not in deployments:
            errors.append(f"hpa {hpa['metadata']['name']}: scales no deployment here")
    for _, d in docs:
        pod = d.get("spec", {}).get("template", {}).get("spec", {})
        for v in pod.get("volumes", []):
            claim = v.get("persistentVolumeClaim", {}).get("claimName")
            if claim and claim not in claims:
                errors.append(f"{d['metadata']['name']}: volume claim {claim} is not in volumes.yaml")
    errors += shard_errors(docs)
    runtimes = {r["metadata"]["name"]: r for r in by_kind(docs, "ServingRuntime")}
    for isvc in by_kind(docs, "InferenceService"):
        model = isvc["spec"]["predictor"]["model"]
        rt = runtimes.get(model.get("runtime"))
        if rt is None or model["modelFormat"]["name"] not in {f["name"] for f in rt["spec"]["supportedModelFormats"]}:
            errors.append(f"inferenceservice {isvc['metadata']['name']}: no runtime here serves its model format")
    return errors


def shard_errors(docs):
    """Each Indexed Job's N is its completions, and the merge Job of its command (`score
    merge`, `phenotype merge`) names its shard folders 0..N-1."""
    errors = []
    jobs = by_kind(docs, "Job")
    for job in jobs:
        if job["spec"].get("completionMode") != "Indexed":
            continue
        name, n = job["metadata"]["name"], job["spec"]["completions"]
        container = job["spec"]["template"]["spec"]["containers"][0]
        env = {e["name"]: e.get("value") for e in container.get("env", [])}
        if env.get("CUTPOSE_SHARD") != f"$(SHARD_INDEX)/{n}":
            errors.append(f"job {name}: CUTPOSE_SHARD {env.get('CUTPOSE_SHARD')} is not index/{n}")
        command = container["args"][0]
        outs = [a.split("=", 1)[1] for a in container["args"] if a.startswith("--out=")]
        if len(outs) != 1 or "$(SHARD_INDEX)" not in outs[0]:
            errors.append(f"job {name}: --out= does not name a folder per $(SHARD_INDEX)")
            continue
        expected = [outs[0].replace("$(SHARD_INDEX)", str(i)) for i in range(n)]
        merges = [m for m in jobs if m["spec"]["template"]["spec"]["containers"][0]["args"][:2] == [command, "merge"]]
        if not merges:
            errors.append(f"job {name}: no `{command} merge` Job for its shards")
        for merge in merges:
            args = merge["spec"]["template"]["spec"]["containers"][0]["args"]
            shards = [a for a in args[2:] if not a.startswith("--")]
            if shards != expected:
                errors.append(f"job {merge['metadata']['name']}: merges {shards}, not the {n} shards {expected}")
    return errors


def metric_errors(texts, known):
    errors = []
    for where, text in texts:
        for name in sorted(set(re.findall(r"\bcutpose_[a-z0-9_]+", text))):
            if name not in known:
                errors.append(f"{where}: {name} is not a series cutpose exports")
    return errors


def dashboard_queries():
    dash = json.loads((HERE / "grafana" / "cutpose-dashboard.json").read_text())
    return [t["expr"] for p in dash["panels"] for t in p.get("targets", [])]


def promtool_errors(rules_doc, queries):
    promtool = shutil.which("promtool")
    if promtool is None:
        return ["promtool not found (Debian: apt-get install prometheus; scripts/test installs it)"]
    errors = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "rules.yaml").write_text(yaml.safe_dump({"groups": rules_doc["spec"]["groups"]}))
        shutil.copy(HERE / "tests" / "alerts_test.yaml", tmp / "alerts_test.yaml")
        plain = [q.replace("$__rate_interval", "5m").replace("$namespace", "default") for q in queries]
        dash_rules = {"groups": [{"name": "dashboard", "rules": [{"record": f"dashboard:q{i}", "expr": q} for i, q in enumerate(plain)]}]}
        (tmp / "dashboard.yaml").write_text(yaml.safe_dump(dash_rules))
        for cmd in (["check", "rules", "rules.yaml", "dashboard.yaml"], ["test", "rules", "alerts_test.yaml"]):
            r = subprocess.run([promtool, *cmd], cwd=tmp, capture_output=True, text=True)
            if r.returncode != 0:
                errors.append(f"promtool {' '.join(cmd)}:\n{r.stdout}{r.stderr}")
    return errors


def self_test(docs):
    """Broken copies must be refused."""
    dep = copy.deepcopy(by_kind(docs, "Deployment")[0])
    dep["spec"]["template"]["spec"]["terminationGracePeriodSeconds"] = 10
    unknown = copy.deepcopy(by_kind(docs, "Service")[0])
    unknown["spec"]["portz"] = []
    rule = copy.deepcopy(by_kind(docs, "PrometheusRule")[0])
    rule["spec"]["groups"][0]["rules"][0]["for"] = "five minutes"
    failures = []
    for job in by_kind(docs, "Job"):
        args = job["spec"]["template"]["spec"]["containers"][0]["args"]
        if args[1:2] != ["merge"]:
            continue
        short = copy.deepcopy(job)
        short_args = short["spec"]["template"]["spec"]["containers"][0]["args"]
        short_args.remove([a for a in args[2:] if not a.startswith("--")][-1])
        if not shard_errors([(n, short if d is job else d) for n, d in docs]):
            failures.append(f"{args[0]} merge missing a shard was accepted")
    if not drain_errors(dep):
        failures.append("a grace period shorter than the drain was accepted")
    if not schema_errors(unknown):
        failures.append("an unknown Service field was accepted")
    if not schema_errors(rule):
        failures.append("a PrometheusRule with a bad duration was accepted")
    if not metric_errors([("x", "rate(cutpose_no_such_metric[5m])")], known_metrics()):
        failures.append("an unknown metric name was accepted")
    return failures


def main():
    docs = list(documents())
    errors = []
    for name, doc in docs:
        errors += [f"{name} {doc.get('kind')}/{doc.get('metadata', {}).get('name')}: {e}" for e in schema_errors(doc)]
    errors += consistency_errors(docs)
    known = known_metrics()
    texts = [(p.name, p.read_text()) for p in sorted(HERE.glob("*.yaml"))]
    texts += [("prometheus-adapter/values.yaml", (HERE / "prometheus-adapter" / "values.yaml").read_text())]
    texts += [("grafana dashboard", "\n".join(dashboard_queries()))]
    errors += metric_errors(texts, known)
    errors += promtool_errors(by_kind(docs, "PrometheusRule")[0], dashboard_queries())
    errors += [f"self-test: {f}" for f in self_test(docs)]
    kinds = sorted({d["kind"] for _, d in docs})
    if errors:
        print("deploy/k8s: FAILED\n  " + "\n  ".join(errors), file=sys.stderr)
        return 1
    print(f"deploy/k8s: {len(docs)} manifests valid ({', '.join(kinds)}); alert rules and dashboard pass promtool")
    return 0


if __name__ == "__main__":
    sys.exit(main())
