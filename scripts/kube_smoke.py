"""Kubernetes smoke test: the manifests under deploy/kubernetes/ run for real with `podman kube play`.

    CONTAINER_ENGINE=../shared/container/engine python scripts/kube_smoke.py   # here (podman)
    python scripts/kube_smoke.py --check-only                                 # the manifests' structure alone

First the manifests' structure is checked (manifest_problems: the same checks as tests/deploy). Then
the serving image is built as scripts/container_smoke.py builds it (the layer cache makes a second
build take seconds; --image uses an existing image instead), and a variant of the Deployment, made
in code from the committed manifest (kube_play_variant), is played with `ENGINE kube play`: the
image just built, a hostPort on 127.0.0.1, a name of its own, and probes that podman can run (see
below). Checked through the pod: /readyz (the readiness probe's path) turns 200, the liveness probe
passes when podman runs it, a POST /v1/predict and a WebSocket /v1/stream session are answered (and
agree), the server runs as the manifest's non-root user with no capabilities, no privilege gain, a
seccomp filter and a read-only root with a writable /tmp, and under the manifest's CPU and memory
limits; stopping the pod (SIGTERM) ends the server with exit code 0. Then `ENGINE kube down` removes
the pod, also when a check failed.

What podman 4.3 (the engine here) does with the manifests, as measured: it plays the Deployment as
one pod (`replicas` aside; ours has none), honours the container's ports with hostPort and hostIP,
env, resources.limits (CPU quota, memory limit; a memory request becomes a reservation, a CPU
request is ignored), runAsUser and runAsGroup (pod or container), readOnlyRootFilesystem,
allowPrivilegeEscalation: false (no_new_privs), capabilities.drop ALL and emptyDir volumes (a
volume of the pod on disk whatever its medium, removed with the pod). It turns the livenessProbe,
alone, into the container's healthcheck, but runs an httpGet probe as `curl` inside the container
(which the image does not have) on the numeric port (a named port becomes 0), and an exec probe as
one shell line (its arguments joined with spaces); this machine has no systemd to schedule it, so
the smoke runs it with `ENGINE healthcheck run`. It ignores readiness and startup probes, runAsNonRoot, the seccomp
profile field (its own default profile applies all the same), lifecycle hooks,
terminationGracePeriodSeconds (stop timeout 10 s), topologySpreadConstraints, annotations, and the
Service, PodDisruptionBudget and HorizontalPodAutoscaler (accepted in the same file, doing nothing):
only the Deployment is played. So the variant turns each httpGet probe into an exec probe that
fetches the same path with the image's Python, and the smoke waits for readiness itself on the
readiness probe's path.

Exit code 0 when every check passes; 1 at the first failed check, after printing the pod's log.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import re
import shlex
import sys
import tempfile
import time
import urllib.error
import urllib.request
from decimal import Decimal
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))

from container_smoke import (  # noqa: E402 (after the path)
    Engine,
    SmokeFailure,
    build_context,
    check,
    exercise_api,
    free_port,
    http,
)

MANIFEST_DIR = REPO / "deploy" / "kubernetes"
DOCKERFILE = REPO / "Dockerfile"
HEALTH_PATH = "/healthz"
READY_PATH = "/readyz"
READY_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 10
KINDS = {
    "Deployment": "apps/v1",
    "Service": "v1",
    "PodDisruptionBudget": "policy/v1",
    "HorizontalPodAutoscaler": "autoscaling/v2",
}
"""What deploy/kubernetes/ must hold, one of each, with the API version each must use."""


# --- the manifests and their structure ---------------------------------------------------------


def load_manifests(directory: Path = MANIFEST_DIR) -> list[dict]:
    """Every document of every *.yaml / *.yml file in the directory, in file-name order."""
    docs: list[dict] = []
    for path in sorted([*directory.glob("*.yaml"), *directory.glob("*.yml")]):
        with path.open() as f:
            docs.extend(doc for doc in yaml.safe_load_all(f) if doc is not None)
    return docs


def by_kind(docs: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for doc in docs:
        out.setdefault(doc.get("kind", "?"), []).append(doc)
    return out


def cpu_cores(quantity: str | int | float) -> Decimal:
    """A Kubernetes CPU quantity ("2", "1.5", "500m") in cores."""
    text = str(quantity)
    return Decimal(text[:-1]) / 1000 if text.endswith("m") else Decimal(text)


_MEMORY_SUFFIXES = {
    "Ki": 2**10, "Mi": 2**20, "Gi": 2**30, "Ti": 2**40,
    "k": 10**3, "M": 10**6, "G": 10**9, "T": 10**12,
}  # fmt: skip


def memory_bytes(quantity: str | int) -> int:
    """A Kubernetes memory quantity ("512Mi", "1G", "1048576") in bytes."""
    match = re.fullmatch(r"(\d+(?:\.\d+)?)([KMGT]i|[kMGT])?", str(quantity))
    if not match:
        raise ValueError(f"not a memory quantity: {quantity!r}")
    return int(Decimal(match[1]) * _MEMORY_SUFFIXES.get(match[2] or "", 1))


def image_user() -> tuple[int, int]:
    """(uid, gid) of the Dockerfile's last USER line, which must be numeric."""
    users = re.findall(r"^USER\s+(\d+):(\d+)\s*$", DOCKERFILE.read_text(), flags=re.MULTILINE)
    if not users:
        raise ValueError("the Dockerfile has no numeric USER uid:gid")
    uid, gid = users[-1]
    return int(uid), int(gid)


def _selects(selector: dict | None, labels: dict, plain: bool = False) -> bool:
    """Whether a label selector (matchLabels only; a Service's is a plain map: plain=True) is
    non-empty and matches the labels."""
    selector = selector or {}
    if not plain and set(selector) != {"matchLabels"}:
        return False  # empty, or matchExpressions, which these manifests do not use: refuse, never half-check
    match = selector if plain else selector["matchLabels"]
    return bool(match) and all(labels.get(k) == v for k, v in match.items())


def _port_number(port: int | str, container: dict) -> int | None:
    """A probe's or Service's target port, by number or by the container port's name."""
    if isinstance(port, int):
        return port if any(p.get("containerPort") == port for p in container.get("ports", [])) else None
    for p in container.get("ports", []):
        if p.get("name") == port:
            return p.get("containerPort")
    return None


def manifest_problems(docs: list[dict]) -> list[str]:
    """Everything that is wrong with the manifests, one sentence each; [] when they are right."""
    problems: list[str] = []
    kinds = by_kind(docs)
    for kind, api in KINDS.items():
        found = kinds.get(kind, [])
        if len(found) != 1:
            problems.append(f"expected one {kind}, found {len(found)}")
        for doc in found:
            if doc.get("apiVersion") != api:
                problems.append(f"{kind} has apiVersion {doc.get('apiVersion')}, expected {api}")
    for doc in docs:
        if doc.get("kind") not in KINDS:
            problems.append(f"unexpected kind {doc.get('kind')!r}")
        if not (doc.get("metadata") or {}).get("name"):
            problems.append(f"a {doc.get('kind')} without metadata.name")
    if problems or len(kinds.get("Deployment", [])) != 1:
        return problems

    deployment = kinds["Deployment"][0]
    name = deployment["metadata"]["name"]
    spec = deployment.get("spec", {})
    template = spec.get("template", {})
    pod_labels = (template.get("metadata") or {}).get("labels") or {}
    pod = template.get("spec", {})
    containers = pod.get("containers", [])
    if len(containers) != 1:
        return [*problems, f"the Deployment's pod has {len(containers)} containers, expected 1"]
    container = containers[0]

    if not _selects(spec.get("selector"), pod_labels):
        problems.append("the Deployment's selector does not match its pod template's labels")
    if "replicas" in spec:
        problems.append("the Deployment sets replicas, which the HorizontalPodAutoscaler owns (reset on every apply)")

    image = container.get("image", "")
    if image.rsplit("/", 1)[-1].split(":")[0] != "trajpred":
        problems.append(f"image {image!r} is not the image the Dockerfile builds (`docker build -t trajpred .`)")

    # Probes: liveness on /healthz, readiness on /readyz, over HTTP to a declared container port.
    for probe, path in (("livenessProbe", HEALTH_PATH), ("readinessProbe", READY_PATH), ("startupProbe", HEALTH_PATH)):
        if probe not in container:
            if probe != "startupProbe":
                problems.append(f"no {probe}")
            continue
        get = container[probe].get("httpGet") or {}
        if get.get("path") != path:
            problems.append(f"{probe} checks {get.get('path')!r}, expected httpGet on {path}")
        if _port_number(get.get("port"), container) is None:
            problems.append(f"{probe} port {get.get('port')!r} is none of the container's ports")

    env = {e["name"]: e.get("value") for e in container.get("env", [])}
    ports = [p.get("containerPort") for p in container.get("ports", [])]
    if env.get("TRAJPRED_HOST") != "0.0.0.0":
        problems.append("TRAJPRED_HOST is not 0.0.0.0: probes and the Service would not reach the server")
    if env.get("TRAJPRED_PORT") is None or int(env["TRAJPRED_PORT"]) not in ports:
        problems.append(f"TRAJPRED_PORT {env.get('TRAJPRED_PORT')!r} is not a declared containerPort ({ports})")
    if pod.get("enableServiceLinks") is not False:
        problems.append("enableServiceLinks is not false: the Service named trajpred would set TRAJPRED_PORT=tcp://...")

    # Security: non-root with a numeric user (the image's), no privilege gain, no capabilities,
    # RuntimeDefault seccomp, a read-only root.
    pod_security = pod.get("securityContext") or {}
    security = {**pod_security, **(container.get("securityContext") or {})}
    if security.get("runAsNonRoot") is not True:
        problems.append("runAsNonRoot is not true")
    uid = security.get("runAsUser")
    if not isinstance(uid, int) or uid == 0:
        problems.append(f"runAsUser {uid!r} is not a numeric non-root uid")
    else:
        image_uid, image_gid = image_user()
        if (uid, security.get("runAsGroup")) != (image_uid, image_gid):
            problems.append(f"runAsUser/runAsGroup {uid}/{security.get('runAsGroup')} differ from the image's USER")
    container_security = container.get("securityContext") or {}
    if container_security.get("allowPrivilegeEscalation") is not False:
        problems.append("allowPrivilegeEscalation is not false")
    if container_security.get("privileged"):
        problems.append("the container is privileged")
    if container_security.get("readOnlyRootFilesystem") is not True:
        problems.append("readOnlyRootFilesystem is not true")
    if "ALL" not in ((container_security.get("capabilities") or {}).get("drop") or []):
        problems.append("capabilities do not drop ALL")
    if (container_security.get("capabilities") or {}).get("add"):
        problems.append("capabilities are added")
    if (security.get("seccompProfile") or {}).get("type") != "RuntimeDefault":
        problems.append("seccompProfile is not RuntimeDefault")
    if pod.get("automountServiceAccountToken") is not False:
        problems.append("automountServiceAccountToken is not false (the service calls no Kubernetes API)")

    # Writable places: emptyDir volumes only, /tmp among them.
    volumes = {v.get("name"): v for v in pod.get("volumes", [])}
    mounts = {m.get("mountPath"): m.get("name") for m in container.get("volumeMounts", [])}
    for path, volume in mounts.items():
        if volume not in volumes:
            problems.append(f"{path} mounts volume {volume!r}, which the pod does not declare")
        elif "emptyDir" not in volumes[volume]:
            problems.append(f"{path} mounts {volume!r}, which is not an emptyDir")
    if "/tmp" not in mounts:
        problems.append("no emptyDir on /tmp under the read-only root")
    metrics_dir = env.get("PROMETHEUS_MULTIPROC_DIR")
    if metrics_dir is not None and metrics_dir not in mounts:
        problems.append(f"PROMETHEUS_MULTIPROC_DIR {metrics_dir} is not a mounted emptyDir (the root is read-only)")

    # Resources: requests and limits for CPU and memory, requests within limits; one server process
    # per CPU of the limit.
    resources = container.get("resources") or {}
    requests, limits = resources.get("requests") or {}, resources.get("limits") or {}
    for kind_ in ("cpu", "memory"):
        if kind_ not in requests or kind_ not in limits:
            problems.append(f"resources do not set both a {kind_} request and a {kind_} limit")
    if not [p for p in problems if p.startswith("resources")]:
        if cpu_cores(requests["cpu"]) > cpu_cores(limits["cpu"]):
            problems.append("the CPU request exceeds the CPU limit")
        if memory_bytes(requests["memory"]) > memory_bytes(limits["memory"]):
            problems.append("the memory request exceeds the memory limit")
        processes = env.get("TRAJPRED_PROCESSES")
        cores = cpu_cores(limits["cpu"])
        if processes is None:
            problems.append("TRAJPRED_PROCESSES is not set (the pod sees the node's cores, not its limit)")
        elif Decimal(processes) != max(1, cores.to_integral_value(rounding="ROUND_CEILING")):
            problems.append(f"TRAJPRED_PROCESSES={processes} is not one per CPU of the limit ({limits['cpu']})")

    # The Service: selects the pods, targets the container's port, no affinity.
    service = kinds["Service"][0]
    service_spec = service.get("spec", {})
    if not _selects(service_spec.get("selector"), pod_labels, plain=True):
        problems.append("the Service's selector does not select the Deployment's pods")
    if service_spec.get("sessionAffinity", "None") != "None":
        problems.append("the Service sets session affinity: the service is stateless, streams need none")
    for port in service_spec.get("ports", []):
        if _port_number(port.get("targetPort", port.get("port")), container) is None:
            problems.append(f"the Service's targetPort {port.get('targetPort')!r} is none of the container's ports")
    if not service_spec.get("ports"):
        problems.append("the Service has no ports")

    # The PodDisruptionBudget: selects the pods, lets one go at a time at the HPA's minimum.
    pdb = kinds["PodDisruptionBudget"][0].get("spec", {})
    if not _selects(pdb.get("selector"), pod_labels):
        problems.append("the PodDisruptionBudget's selector does not select the Deployment's pods")
    if ("minAvailable" in pdb) == ("maxUnavailable" in pdb):
        problems.append("the PodDisruptionBudget must set exactly one of minAvailable and maxUnavailable")

    # The HorizontalPodAutoscaler: this Deployment, on CPU utilisation, at least 2 replicas.
    hpa = kinds["HorizontalPodAutoscaler"][0].get("spec", {})
    target = hpa.get("scaleTargetRef") or {}
    if (target.get("apiVersion"), target.get("kind"), target.get("name")) != ("apps/v1", "Deployment", name):
        problems.append(f"the HorizontalPodAutoscaler scales {target}, not Deployment {name}")
    minimum, maximum = hpa.get("minReplicas", 1), hpa.get("maxReplicas", 0)
    if not 2 <= minimum <= maximum:
        problems.append(f"HorizontalPodAutoscaler replicas {minimum}..{maximum}: want 2 <= min <= max")
    cpu_metrics = [
        m
        for m in hpa.get("metrics", [])
        if m.get("type") == "Resource"
        and (m.get("resource") or {}).get("name") == "cpu"
        and ((m.get("resource") or {}).get("target") or {}).get("type") == "Utilization"
    ]
    if not cpu_metrics:
        problems.append("the HorizontalPodAutoscaler has no CPU utilisation target")
    if "minAvailable" in pdb and isinstance(pdb["minAvailable"], int) and pdb["minAvailable"] >= minimum:
        problems.append("the PodDisruptionBudget's minAvailable leaves no pod evictable at the HPA's minimum")
    return problems


# --- the variant that podman kube play runs ----------------------------------------------------


def _exec_probe(probe: dict, port: int) -> dict:
    """The probe with its httpGet replaced by an exec of the image's Python fetching the same path.

    One argument holding the whole shell line: podman joins an exec probe's arguments with spaces
    into a shell command, which would break a multi-argument one's quoting."""
    get = probe["httpGet"]
    url = f"http://127.0.0.1:{port}{get['path']}"
    timeout = probe.get("timeoutSeconds", 1)
    line = f"python3 -c \"import urllib.request as r; r.urlopen('{url}', timeout={timeout})\""
    out = {k: v for k, v in probe.items() if k != "httpGet"}
    out["exec"] = {"command": [line]}
    return out


def kube_play_variant(docs: list[dict], image: str, host_port: int, name: str) -> dict:
    """The Deployment as podman should play it here (the committed documents are left unchanged):
    named `name` (a pod of its own), running `image`, its HTTP port published on 127.0.0.1:host_port,
    httpGet probes as exec probes podman can run (see the module's docstring), and its volumes named
    after it (podman makes a pod volume of each emptyDir under the volume's name)."""
    deployment = copy.deepcopy(next(d for d in docs if d.get("kind") == "Deployment"))
    deployment["metadata"]["name"] = name
    pod = deployment["spec"]["template"]["spec"]
    container = pod["containers"][0]
    container["image"] = image
    http_port = next(p for p in container["ports"] if p.get("name") == "http")
    http_port.update(hostPort=host_port, hostIP="127.0.0.1")
    for probe in ("livenessProbe", "readinessProbe", "startupProbe"):
        if "httpGet" in container.get(probe, {}):
            port = _port_number(container[probe]["httpGet"]["port"], container)
            container[probe] = _exec_probe(container[probe], port)
    renamed = {v["name"]: f"{name}-{v['name']}" for v in pod.get("volumes", [])}
    for volume in pod.get("volumes", []):
        volume["name"] = renamed[volume["name"]]
    for mount in container.get("volumeMounts", []):
        mount["name"] = renamed.get(mount["name"], mount["name"])
    return deployment


# --- the run ------------------------------------------------------------------------------------


def played_ids(output: str) -> dict[str, list[str]]:
    """{"Pod": [ids], "Container": [ids]} from `kube play`'s output."""
    ids: dict[str, list[str]] = {}
    section = None
    for line in output.splitlines():
        line = line.strip()
        if line.endswith(":") and line[:-1] in ("Pod", "Pods", "Container", "Containers"):
            section = line[:-1].rstrip("s")
        elif section and re.fullmatch(r"[0-9a-f]{64}", line):
            ids.setdefault(section, []).append(line)
    return ids


def wait_ready(engine: Engine, container: str, url: str) -> dict:
    """The readiness path's body once it answers 200; fails if the container stops or time runs out."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    polls = 0
    while time.monotonic() < deadline:
        try:
            status, body = http(url + READY_PATH, timeout=1.0)
            if status == 200:
                return body
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass  # not listening yet
        polls += 1
        if polls % 20 == 0:
            running = engine.output("inspect", "--format", "{{.State.Running}}", container)
            check(running == "true", "the server's container exited before it was ready")
        time.sleep(0.1)
    raise SmokeFailure(f"not ready within {READY_TIMEOUT_S:.0f} s")


def check_pod_security(engine: Engine, container: str, deployment: dict) -> dict:
    """The server (PID 1) runs as the manifest's user with nothing more than the manifest allows."""
    pod = deployment["spec"]["template"]["spec"]
    spec = pod["containers"][0]
    security = {**(pod.get("securityContext") or {}), **(spec.get("securityContext") or {})}
    status = engine.output("exec", container, "cat", "/proc/1/status")
    fields = {line.split(":", 1)[0]: line.split(":", 1)[1].split() for line in status.splitlines() if ":" in line}
    check(fields["Uid"] == [str(security["runAsUser"])] * 4, f"PID 1 runs as Uid {fields['Uid']}")
    check(fields["Gid"] == [str(security["runAsGroup"])] * 4, f"PID 1 runs as Gid {fields['Gid']}")
    check(fields["NoNewPrivs"] == ["1"], "no_new_privs is off: allowPrivilegeEscalation was not applied")
    check(int(fields["CapEff"][0], 16) == 0 and int(fields["CapBnd"][0], 16) == 0, f"capabilities left: {fields}")
    check(fields["Seccomp"] == ["2"], f"no seccomp filter on the server (Seccomp: {fields['Seccomp']})")
    # Writable: the emptyDir mounts, and nothing of the image (its root, the model store).
    wanted = {m["mountPath"]: not m.get("readOnly", False) for m in spec.get("volumeMounts", [])}
    wanted.update({"/": False, "/opt/trajpred": False, "/opt/venv": False})
    probe = (
        "import json, os, sys\n"
        "out = {}\n"
        "for d in sys.argv[1:]:\n"
        "    p = os.path.join(d, '.kube-smoke')\n"
        "    try:\n"
        "        open(p, 'w').close(); os.remove(p); out[d] = True\n"
        "    except OSError:\n"
        "        out[d] = False\n"
        "print(json.dumps(out))"
    )
    writable = json.loads(engine.output("exec", container, "python3", "-c", probe, *wanted))
    check(writable == wanted, f"writable places {writable}, expected {wanted} (read-only root, emptyDir mounts)")
    places = [d for d, ok in wanted.items() if ok]
    return {"uid": security["runAsUser"], "gid": security["runAsGroup"], "writable": places}


def server_processes(engine: Engine, container: str) -> int:
    """How many `trajpred serve` processes run in the container (several with TRAJPRED_PROCESSES > 1:
    a supervisor and its servers, where the image supports it); reported, not checked."""
    probe = (
        "import os\n"
        "n = 0\n"
        "for pid in filter(str.isdigit, os.listdir('/proc')):\n"
        "    try:\n"
        "        argv = open(f'/proc/{pid}/cmdline', 'rb').read().split(b'\\0')\n"
        "    except OSError:\n"
        "        continue\n"
        "    n += any(a.endswith(b'/trajpred') for a in argv) and b'serve' in argv\n"
        "print(n)"
    )
    return int(engine.output("exec", container, "python3", "-c", probe))


def check_limits(engine: Engine, container: str, deployment: dict) -> dict:
    """The container's cgroup limits are the manifest's CPU and memory limits."""
    limits = deployment["spec"]["template"]["spec"]["containers"][0]["resources"]["limits"]
    inspected = json.loads(engine.output("inspect", "--format", "{{json .HostConfig}}", container))
    quota, period = inspected.get("CpuQuota") or 0, inspected.get("CpuPeriod") or 0
    cpus = Decimal(quota) / Decimal(period) if period else Decimal(inspected.get("NanoCpus") or 0) / 10**9
    check(cpus == cpu_cores(limits["cpu"]), f"CPU limit {cpus} in the pod, {limits['cpu']} in the manifest")
    memory = inspected.get("Memory") or 0
    check(memory == memory_bytes(limits["memory"]), f"memory limit {memory} B, {limits['memory']} in the manifest")
    return {"cpus": str(cpus), "memory_mib": memory // 2**20}


def check_liveness(engine: Engine, container: str) -> None:
    """podman's healthcheck, made from the liveness probe, passes when run (no systemd timer here)."""
    result = engine.run("healthcheck", "run", container, check=False)
    detail = (result.stdout + result.stderr).strip()
    check(result.returncode == 0, f"the liveness probe failed ({result.returncode}): {detail}")


def check_env(engine: Engine, container: str, deployment: dict) -> None:
    """The manifest's environment reaches the server."""
    wanted = {e["name"]: e["value"] for e in deployment["spec"]["template"]["spec"]["containers"][0].get("env", [])}
    env = json.loads(engine.output("inspect", "--format", "{{json .Config.Env}}", container))
    seen = dict(item.split("=", 1) for item in env)
    missing = {k: v for k, v in wanted.items() if seen.get(k) != v}
    check(not missing, f"the container's environment lacks {missing}")


def check_metrics(url: str) -> float:
    """/metrics answers and counts the POST /v1/predict that exercise_api made (summed over the
    server processes, from the multiprocess directory); the count seen."""
    with urllib.request.urlopen(url + "/metrics", timeout=10) as response:
        check(response.status == 200, f"/metrics answered {response.status}")
        text = response.read().decode()
    counted = 0.0
    for line in text.splitlines():
        predict = 'route="/v1/predict"' in line and 'status="200"' in line
        if line.startswith("trajpred_http_requests_total{") and predict:
            counted += float(line.rsplit(" ", 1)[1])
    check(counted >= 1, "/metrics does not count the POST /v1/predict made through the pod")
    return counted


def stop_pod(engine: Engine, pod: str, container: str) -> tuple[float, int, str]:
    """Stop the pod (SIGTERM to the server): (seconds, the server's exit code, its log)."""
    started = time.monotonic()
    engine.run("pod", "stop", "-t", str(STOP_TIMEOUT_S), pod, timeout=60)
    stop_s = time.monotonic() - started
    exit_code = int(engine.output("inspect", "--format", "{{.State.ExitCode}}", container))
    logs = engine.run("logs", container, check=False)
    return stop_s, exit_code, logs.stdout + logs.stderr


def build_image(engine: Engine, tag: str) -> float:
    """Build the serving image as scripts/container_smoke.py does; seconds taken."""
    with build_context(force_stand_in=False) as (context, model_note):
        print(f"model: {model_note}", flush=True)
        started = time.monotonic()
        build = engine.run("build", "-t", tag, str(context), check=False, timeout=900)
        if build.returncode != 0:
            tail = "\n".join((build.stdout + build.stderr).splitlines()[-60:])
            raise SmokeFailure(f"build failed ({build.returncode}):\n{tail}")
        return time.monotonic() - started


def smoke(engine: Engine, image: str | None, tag: str) -> None:
    docs = load_manifests()
    problems = manifest_problems(docs)
    check(not problems, "the manifests are wrong:\n  " + "\n  ".join(problems))
    print(f"engine: {shlex.join(engine.argv)}\nmanifests: {len(docs)} documents in {MANIFEST_DIR.relative_to(REPO)}")
    if image is None:
        build_s = build_image(engine, tag)
        print(f"built {tag} in {build_s:.1f} s", flush=True)
        image = tag
    else:
        check(engine.run("image", "exists", image, check=False).returncode == 0, f"no image {image}")

    name = f"trajpred-kube-smoke-{os.getpid()}"
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    variant = kube_play_variant(docs, image, port, name)
    with tempfile.TemporaryDirectory(prefix="trajpred-kube-") as tmp:
        played = Path(tmp) / "deployment.yaml"
        played.write_text(yaml.safe_dump(variant, sort_keys=False))
        container = pod = None
        try:
            started = time.monotonic()
            # --build=false: never build an image from a directory named like it (kube play would).
            result = engine.run("kube", "play", "--build=false", str(played), timeout=180)
            ids = played_ids(result.stdout)
            check(len(ids.get("Pod", [])) == 1 and len(ids.get("Container", [])) == 1, f"kube play made {ids}")
            pod, container = ids["Pod"][0], ids["Container"][0]
            ready = wait_ready(engine, container, url)
            ready_s = time.monotonic() - started
            print(f"ready after {ready_s:.2f} s through 127.0.0.1:{port}: {ready['model']}", flush=True)
            check_liveness(engine, container)
            check_env(engine, container, variant)
            user = check_pod_security(engine, container, variant)
            limits = check_limits(engine, container, variant)
            processes = server_processes(engine, container)
            api = exercise_api(url)
            predicts = check_metrics(url)
            stop_s, exit_code, log = stop_pod(engine, pod, container)
            check(exit_code == 0, f"the server exited with {exit_code} on SIGTERM")
            check("Application shutdown complete" in log and "Traceback" not in log, f"unclean shutdown:\n{log}")
        except SmokeFailure:
            if container:
                logs = engine.run("logs", container, check=False)
                print(f"--- pod log ---\n{logs.stdout}{logs.stderr}--- end of log ---", file=sys.stderr)
            raise
        finally:
            down = engine.run("kube", "down", str(played), check=False, timeout=120)
            if down.returncode != 0:
                print(f"kube down failed ({down.returncode}): {down.stderr.strip()}", file=sys.stderr)
        if pod is not None:
            left = engine.run("pod", "exists", pod, check=False).returncode == 0
            check(not left, f"pod {pod} is still there after kube down")

    print(
        f"""
checks passed
  kube play of the Deployment ({name}), hostPort 127.0.0.1:{port}
  readiness ({READY_PATH}) after {ready_s:.2f} s; liveness probe ({HEALTH_PATH}) passes as podman runs it
  POST /v1/predict; /v1/stream: {api["stream_frames"]} frames, {api["predicting_frames"]} predicting, equal to REST
  /metrics counts {predicts:g} POST /v1/predict answered 200
  uid/gid {user["uid"]}/{user["gid"]}, no capabilities, no_new_privs, seccomp filter
  read-only root; writable: {", ".join(user["writable"])}
  limits in the pod: {limits["cpus"]} CPUs, {limits["memory_mib"]} MiB; `trajpred serve` processes: {processes}
  pod stop (SIGTERM): exit code {exit_code} in {stop_s:.2f} s; kube down removed the pod
model served     {api["model"]["name"]}/{api["model"]["version"]}"""
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tag", default="trajpred:smoke", help="image tag to build (default trajpred:smoke)")
    parser.add_argument("--image", help="play this existing image instead of building one")
    parser.add_argument("--check-only", action="store_true", help="check the manifests' structure, run nothing")
    args = parser.parse_args(argv)
    if args.check_only:
        problems = manifest_problems(load_manifests())
        for problem in problems:
            print(f"manifest problem: {problem}", file=sys.stderr)
        print("manifests: " + ("FAILED" if problems else "ok"))
        return 1 if problems else 0
    engine = Engine(os.environ.get("CONTAINER_ENGINE", "docker"))
    try:
        smoke(engine, args.image, args.tag)
    except FileNotFoundError as missing:
        print(f"kube smoke test FAILED: no engine {missing.filename!r} (set CONTAINER_ENGINE)", file=sys.stderr)
        return 1
    except SmokeFailure as failure:
        print(f"kube smoke test FAILED: {failure}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
