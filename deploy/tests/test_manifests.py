"""Checks of the Kubernetes manifests in deploy/k8s.

Every rendered object is validated in strict mode (unknown fields are errors)
against the Kubernetes OpenAPI schemas that the kubernetes-validate package
ships, for the oldest version the manifests support (1.30: the preStop
`sleep` action) and the newest one the package has. ServiceMonitor is a CRD
with no built-in schema: it is checked against SERVICEMONITOR_SCHEMA below,
the part of the Prometheus Operator's CRD these manifests use. Then the
properties the schemas cannot express: Pod Security "restricted", the
probes, the shutdown timing, thread counts from the CPU limit, and that every
selector picks the pods it should.
"""
import copy
import json
import re
import shutil
import subprocess
from pathlib import Path

import jsonschema
import kubernetes_validate
import pytest
import yaml

from kustomize_render import containers_of, pod_spec_of, render

ROOT = Path(__file__).resolve().parents[2]
K8S = ROOT / "deploy" / "k8s"
DIRS = {
    "base": K8S / "base",
    "production": K8S / "overlays" / "production",
    "jobs": K8S / "jobs",
}
OLDEST_K8S = "1.30.0"
K8S_VERSIONS = [OLDEST_K8S, kubernetes_validate.utils.latest_version()]
GRPC_PORT = 50051

# The fields of monitoring.coreos.com/v1 ServiceMonitor used here, with the
# CRD's types; additionalProperties false so a misspelt field fails.
SERVICEMONITOR_SCHEMA = {
    "type": "object",
    "required": ["apiVersion", "kind", "metadata", "spec"],
    "additionalProperties": False,
    "properties": {
        "apiVersion": {"const": "monitoring.coreos.com/v1"},
        "kind": {"const": "ServiceMonitor"},
        "metadata": {
            "type": "object",
            "required": ["name"],
            "properties": {
                "name": {"type": "string"},
                "namespace": {"type": "string"},
                "labels": {"type": "object", "additionalProperties": {"type": "string"}},
            },
        },
        "spec": {
            "type": "object",
            "required": ["selector", "endpoints"],
            "additionalProperties": False,
            "properties": {
                "selector": {
                    "type": "object",
                    "additionalProperties": False,
                    "properties": {"matchLabels": {"type": "object", "additionalProperties": {"type": "string"}}},
                },
                "namespaceSelector": {"type": "object"},
                "endpoints": {
                    "type": "array",
                    "minItems": 1,
                    "items": {
                        "type": "object",
                        "required": ["port"],
                        "additionalProperties": False,
                        "properties": {
                            "port": {"type": "string"},
                            "path": {"type": "string", "pattern": "^/"},
                            "scheme": {"enum": ["http", "https"]},
                            "interval": {"type": "string", "pattern": "^[0-9]+(ms|s|m|h)$"},
                            "scrapeTimeout": {"type": "string", "pattern": "^[0-9]+(ms|s|m|h)$"},
                        },
                    },
                },
            },
        },
    },
}


def rendered(name):
    return render(DIRS[name])


def all_rendered():
    return [(name, obj) for name in DIRS for obj in rendered(name)]


def one(objects, kind, name=None):
    found = [o for o in objects if o["kind"] == kind and (name is None or o["metadata"]["name"] == name)]
    assert len(found) == 1, f"expected one {kind} {name or ''}, found {len(found)}"
    return found[0]


def selects(selector, labels):
    """matchLabels semantics (the only form these manifests use)."""
    assert set(selector) <= {"matchLabels"}, f"selector form not checked here: {selector}"
    return all(labels.get(k) == v for k, v in selector["matchLabels"].items())


def cpu_cores(quantity):
    q = str(quantity)
    return float(q[:-1]) / 1000 if q.endswith("m") else float(q)


def seconds(duration):
    m = re.fullmatch(r"(\d+)(ms|s|m|h)", duration)
    return int(m.group(1)) * {"ms": 0.001, "s": 1, "m": 60, "h": 3600}[m.group(2)]


# --- rendering -----------------------------------------------------------------


@pytest.mark.parametrize("name", DIRS)
def test_renders(name):
    objects = rendered(name)
    assert objects, f"{name} rendered nothing"
    keys = [(o["kind"], o["metadata"].get("namespace"), o["metadata"]["name"]) for o in objects]
    assert len(keys) == len(set(keys)), f"duplicate objects in {name}: {keys}"


def kustomize_command():
    if shutil.which("kustomize"):
        return ["kustomize", "build"]
    if shutil.which("kubectl"):
        return ["kubectl", "kustomize"]
    return None


@pytest.mark.parametrize("name", DIRS)
def test_renderer_agrees_with_kustomize(name):
    cmd = kustomize_command()
    if cmd is None:
        pytest.skip("no kustomize or kubectl on PATH: the built-in renderer is not cross-checked")
    out = subprocess.run(cmd + [str(DIRS[name])], check=True, capture_output=True, text=True).stdout
    theirs = [d for d in yaml.safe_load_all(out) if d]

    def keyed(objects):
        return {(o["kind"], o["metadata"].get("namespace"), o["metadata"]["name"]): o for o in objects}

    assert keyed(rendered(name)) == keyed(theirs)


# --- schemas -------------------------------------------------------------------


@pytest.mark.parametrize("version", K8S_VERSIONS)
def test_every_object_validates_strictly(version):
    checked = 0
    for source, obj in all_rendered():
        if obj["kind"] == "ServiceMonitor":
            with pytest.raises(kubernetes_validate.utils.SchemaNotFoundError):
                kubernetes_validate.validate(obj, version, strict=True)
            jsonschema.validate(obj, SERVICEMONITOR_SCHEMA)
        else:
            try:
                kubernetes_validate.validate(obj, version, strict=True)
            except kubernetes_validate.ValidationError as e:
                path = ".".join(str(p) for p in e.path)
                pytest.fail(f"{source} {obj['kind']}/{obj['metadata']['name']} against {version}: {path}: {e.message}")
        checked += 1
    assert checked >= 10


def test_strict_validation_rejects_an_unknown_field():
    # The control for the test above: strict mode does fail on a typo.
    deployment = copy.deepcopy(one(rendered("base"), "Deployment"))
    deployment["spec"]["template"]["spec"]["containers"][0]["imagePullPolicyy"] = "Always"
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(deployment, OLDEST_K8S, strict=True)
    monitor = copy.deepcopy(one(rendered("base"), "ServiceMonitor"))
    monitor["spec"]["endpoints"][0]["intervall"] = "15s"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(monitor, SERVICEMONITOR_SCHEMA)


# --- Pod Security "restricted" ---------------------------------------------------

RESTRICTED_VOLUME_TYPES = {
    "configMap",
    "csi",
    "downwardAPI",
    "emptyDir",
    "ephemeral",
    "persistentVolumeClaim",
    "projected",
    "secret",
}


def restricted_violations(pod):
    """The checks of the Pod Security Standard "restricted" profile (v1.30+)."""
    out = []
    psc = pod.get("securityContext", {})
    for flag in ("hostNetwork", "hostPID", "hostIPC"):
        if pod.get(flag):
            out.append(flag)
    for vol in pod.get("volumes", []):
        types = set(vol) - {"name"}
        if not types <= RESTRICTED_VOLUME_TYPES:
            out.append(f"volume {vol['name']}: {types}")
    for c in pod.get("initContainers", []) + pod["containers"]:
        sc = c.get("securityContext", {})
        name = c["name"]
        if sc.get("privileged"):
            out.append(f"{name}: privileged")
        if sc.get("allowPrivilegeEscalation") is not False:
            out.append(f"{name}: allowPrivilegeEscalation not false")
        if "ALL" not in sc.get("capabilities", {}).get("drop", []):
            out.append(f"{name}: capabilities not dropping ALL")
        if set(sc.get("capabilities", {}).get("add", [])) - {"NET_BIND_SERVICE"}:
            out.append(f"{name}: adds capabilities")
        if not sc.get("runAsNonRoot", psc.get("runAsNonRoot")):
            out.append(f"{name}: runAsNonRoot not true")
        if sc.get("runAsUser", psc.get("runAsUser")) == 0:
            out.append(f"{name}: runAsUser 0")
        seccomp = sc.get("seccompProfile", psc.get("seccompProfile", {})).get("type")
        if seccomp not in ("RuntimeDefault", "Localhost"):
            out.append(f"{name}: seccompProfile {seccomp}")
        if any(p.get("hostPort") for p in c.get("ports", [])):
            out.append(f"{name}: hostPort")
        # Not in the standard, but asked of every container here.
        if sc.get("readOnlyRootFilesystem") is not True:
            out.append(f"{name}: root filesystem writable")
    return out


def workloads():
    return [(src, o) for src, o in all_rendered() if pod_spec_of(o) is not None]


def test_every_pod_is_restricted():
    found = workloads()
    assert {o["kind"] for _, o in found} == {"Deployment", "Job"}
    for src, obj in found:
        assert restricted_violations(pod_spec_of(obj)) == [], f"{src} {obj['kind']}/{obj['metadata']['name']}"


def test_restricted_check_catches_a_loosened_pod():
    pod = copy.deepcopy(pod_spec_of(one(rendered("base"), "Deployment")))
    pod["containers"][0]["securityContext"]["allowPrivilegeEscalation"] = True
    pod["securityContext"].pop("seccompProfile")
    pod["volumes"].append({"name": "h", "hostPath": {"path": "/"}})
    assert len(restricted_violations(pod)) == 3


def test_image_user_matches_pod_user():
    # runAsNonRoot needs a numeric user to verify; it must be the image's.
    dockerfile = (ROOT / "deploy" / "Dockerfile").read_text()
    users = set(re.findall(r"^USER (\d+)(?::(\d+))?$", dockerfile, re.M))
    assert users == {("10001", "10001")}
    for _, obj in workloads():
        psc = pod_spec_of(obj)["securityContext"]
        assert (psc["runAsUser"], psc["runAsGroup"]) == (10001, 10001)


# --- the service Deployment ------------------------------------------------------


@pytest.fixture(params=["base", "production"])
def service_objects(request):
    return rendered(request.param)


def server_container(deployment):
    return one([{"kind": "c", "metadata": {"name": c["name"]}, **c} for c in containers_of(deployment)], "c", "wysiwyd")


def env_of(container):
    return {e["name"]: e for e in container.get("env", [])}


def test_probes(service_objects):
    c = server_container(one(service_objects, "Deployment"))
    ready, live, startup = c["readinessProbe"], c["livenessProbe"], c["startupProbe"]
    # Readiness over grpc.health.v1 on the gRPC port (grpc probes take a number).
    assert ready["grpc"]["port"] == GRPC_PORT
    assert {"name": "grpc", "containerPort": GRPC_PORT, "protocol": "TCP"} in c["ports"]
    assert live["httpGet"]["path"] == "/health/live"
    assert live["httpGet"]["port"] in {p["name"] for p in c["ports"]}
    assert "grpc" in startup or "httpGet" in startup
    for probe in (ready, live, startup):
        # A saturated pod answers late: no flapping on one slow answer.
        assert probe["timeoutSeconds"] >= 3
        assert probe["failureThreshold"] >= 3
    # Startup gets at least a minute for model load and warm-up.
    assert startup["periodSeconds"] * startup["failureThreshold"] >= 60


def test_shutdown_fits_the_grace_period(service_objects):
    deployment = one(service_objects, "Deployment")
    pod = pod_spec_of(deployment)
    c = server_container(deployment)
    pre_stop = c["lifecycle"]["preStop"]["sleep"]["seconds"]
    drain = float(env_of(c)["WYSIWYD_DRAIN_TIMEOUT_S"]["value"])
    assert pre_stop >= 3
    assert pod["terminationGracePeriodSeconds"] > pre_stop + drain


def test_thread_counts_follow_the_cpu_limit(service_objects):
    c = server_container(one(service_objects, "Deployment"))
    env = env_of(c)
    for name in ("TOKIO_WORKER_THREADS", "WYSIWYD_IFST_WORKERS", "WYSIWYD_MDCNET_WORKERS"):
        ref = env[name]["valueFrom"]["resourceFieldRef"]
        assert ref == {"containerName": c["name"], "resource": "limits.cpu", "divisor": "1"}, name
    # One intra-op thread per session: the parallelism is in the workers.
    assert env["WYSIWYD_IFST_THREADS"]["value"] == env["WYSIWYD_MDCNET_THREADS"]["value"] == "1"
    limits, requests = c["resources"]["limits"], c["resources"]["requests"]
    assert cpu_cores(limits["cpu"]) >= 1
    # Guaranteed QoS: whole cores, no CPU or memory overcommit.
    assert limits == requests


def test_listens_on_the_pod_network(service_objects):
    env = env_of(server_container(one(service_objects, "Deployment")))
    assert env["WYSIWYD_GRPC_ADDR"]["value"] == f"0.0.0.0:{GRPC_PORT}"
    assert env["WYSIWYD_HTTP_ADDR"]["value"].startswith("0.0.0.0:")


def test_selectors_match_the_pods(service_objects):
    deployment = one(service_objects, "Deployment")
    pod_labels = deployment["spec"]["template"]["metadata"]["labels"]
    assert selects(deployment["spec"]["selector"], pod_labels)
    pdb = one(service_objects, "PodDisruptionBudget")
    assert selects(pdb["spec"]["selector"], pod_labels)
    hpa = one(service_objects, "HorizontalPodAutoscaler")
    ref = hpa["spec"]["scaleTargetRef"]
    assert (ref["apiVersion"], ref["kind"], ref["name"]) == ("apps/v1", "Deployment", deployment["metadata"]["name"])
    assert "replicas" not in deployment["spec"], "the HPA owns the replica count"
    for constraint in pod_spec_of(deployment)["topologySpreadConstraints"]:
        assert selects(constraint["labelSelector"], pod_labels)
    container_ports = {p["name"] for p in server_container(deployment)["ports"]}
    services = [o for o in service_objects if o["kind"] == "Service"]
    for svc in services:
        assert svc["spec"]["selector"] == deployment["spec"]["selector"]["matchLabels"]
        assert {p["targetPort"] for p in svc["spec"]["ports"]} <= container_ports
    # Job pods (densify-dataset) must never become service endpoints.
    for _, job in workloads():
        if job["kind"] == "Job":
            assert not selects({"matchLabels": services[0]["spec"]["selector"]}, job["spec"]["template"]["metadata"]["labels"])


def test_services(service_objects):
    cluster_ip = one(service_objects, "Service", "wysiwyd")
    headless = one(service_objects, "Service", "wysiwyd-headless")
    assert cluster_ip["spec"].get("type", "ClusterIP") == "ClusterIP" and "clusterIP" not in cluster_ip["spec"]
    assert headless["spec"]["clusterIP"] == "None"
    assert [p["port"] for p in headless["spec"]["ports"]] == [GRPC_PORT]


def test_hpa_metrics(service_objects):
    hpa = one(service_objects, "HorizontalPodAutoscaler")
    metrics = {m["type"]: m for m in hpa["spec"]["metrics"]}
    assert metrics["Resource"]["resource"]["name"] == "cpu"
    pods = metrics["Pods"]["pods"]
    assert pods["metric"]["name"] == "wysiwyd_in_flight_frames"
    assert pods["target"]["type"] == "AverageValue"
    assert 2 <= hpa["spec"]["minReplicas"] < hpa["spec"]["maxReplicas"]
    # The prometheus-adapter rule that serves the metric is documented.
    readme = (K8S / "README.md").read_text()
    assert 'seriesQuery: \'wysiwyd_in_flight_frames{namespace!="",pod!=""}\'' in readme


def test_servicemonitor_scrapes_one_service(service_objects):
    monitor = one(service_objects, "ServiceMonitor")
    services = [o for o in service_objects if o["kind"] == "Service"]
    picked = [s for s in services if selects(monitor["spec"]["selector"], s["metadata"]["labels"])]
    # One Service, or Prometheus would scrape every pod twice.
    assert [s["metadata"]["name"] for s in picked] == ["wysiwyd"]
    port_names = {p["name"] for p in picked[0]["spec"]["ports"]}
    for endpoint in monitor["spec"]["endpoints"]:
        assert endpoint["port"] in port_names
        assert endpoint["path"] == "/metrics"
        assert seconds(endpoint["scrapeTimeout"]) < seconds(endpoint["interval"])


def test_production_overlay_changes_what_it_says():
    base, prod = rendered("base"), rendered("production")
    assert all(o["metadata"].get("namespace") == "wysiwyd" for o in prod if o["kind"] != "Namespace")
    ns = one(prod, "Namespace")
    assert ns["metadata"]["labels"]["pod-security.kubernetes.io/enforce"] == "restricted"
    c = server_container(one(prod, "Deployment"))
    assert c["image"] == "registry.example.com/wysiwyd:0.1.0"
    assert c["resources"]["limits"]["cpu"] == "4"
    assert server_container(one(base, "Deployment"))["resources"]["limits"]["cpu"] == "2"
    assert one(prod, "HorizontalPodAutoscaler")["spec"]["maxReplicas"] == 20


# --- the densify-dataset Job -------------------------------------------------------


def test_indexed_job_shards_match_completions():
    objects = rendered("jobs")
    job = one(objects, "Job")
    spec = job["spec"]
    assert spec["completionMode"] == "Indexed"
    args = containers_of(job)[0]["args"]
    assert args[0] == "densify-dataset"
    shard = args[args.index("--shard") + 1]
    m = re.fullmatch(r"\$\(JOB_COMPLETION_INDEX\)/(\d+)", shard)
    assert m, shard
    assert int(m.group(1)) == spec["completions"]
    assert spec["parallelism"] <= spec["completions"]
    for flag in ("--kitti", "--out"):
        assert flag in args
    # $(VAR) in args expands only for variables the container declares.
    env = env_of(containers_of(job)[0])
    fr = env["JOB_COMPLETION_INDEX"]["valueFrom"]["fieldRef"]["fieldPath"]
    assert fr == "metadata.annotations['batch.kubernetes.io/job-completion-index']"
    claims = {v["persistentVolumeClaim"]["claimName"] for v in pod_spec_of(job)["volumes"] if "persistentVolumeClaim" in v}
    pvcs = {o["metadata"]["name"] for o in objects if o["kind"] == "PersistentVolumeClaim"}
    assert claims and claims <= pvcs
    assert spec["completions"] > 1 and "ReadWriteMany" in one(objects, "PersistentVolumeClaim")["spec"]["accessModes"]


# --- the Grafana dashboard ---------------------------------------------------------


def test_dashboard_queries_known_metrics():
    dashboard = json.loads((ROOT / "deploy" / "grafana" / "wysiwyd.json").read_text())
    readme = (ROOT / "README.md").read_text()
    known = set(re.findall(r"^\| `(wysiwyd_[a-z_]+)` \|", readme, re.M)) | {"wysiwyd_in_flight_frames"}
    assert "wysiwyd_frame_duration_seconds" in known, "README Metrics table not found"
    exprs = [t["expr"] for p in dashboard["panels"] for t in p.get("targets", [])]
    assert exprs
    used = set()
    for expr in exprs:
        names = {re.sub(r"_(bucket|sum|count)$", "", n) for n in re.findall(r"\bwysiwyd_[a-z_]+", expr)}
        assert names and names <= known, expr
        used |= names
    assert known <= used, f"metrics with no panel: {known - used}"
    latency = next(p for p in dashboard["panels"] if "histogram_quantile" in json.dumps(p.get("targets", [])))
    steps = latency["fieldConfig"]["defaults"]["thresholds"]["steps"]
    assert any(s.get("value") == 0.058 for s in steps), "no 58 ms threshold on the latency panel"
