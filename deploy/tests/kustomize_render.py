"""A small renderer for the kustomizations in deploy/k8s, so the manifest tests
run without a kustomize binary.

It implements exactly the kustomization fields those directories use and
refuses any other, so it cannot silently render something different from
kustomize: `resources` (files and directories, recursively), `namespace`,
`images` (newName / newTag / digest) and `patches` given as JSON 6902 operation
lists (inline `patch` or `path`) with a `target`. When a kustomize binary is
installed, test_manifests.py also checks that both render the same objects.
"""
import copy
from pathlib import Path

import yaml

SUPPORTED_FIELDS = {"apiVersion", "kind", "resources", "namespace", "images", "patches"}

# Kinds that take no namespace (of those a wysiwyd deployment could hold).
CLUSTER_SCOPED = {
    "Namespace",
    "PersistentVolume",
    "StorageClass",
    "ClusterRole",
    "ClusterRoleBinding",
    "CustomResourceDefinition",
    "APIService",
    "PriorityClass",
}


class RenderError(Exception):
    pass


def load_yaml_documents(path):
    with open(path) as f:
        return [d for d in yaml.safe_load_all(f) if d is not None]


def render(directory):
    """Returns the list of objects kustomize would build from `directory`."""
    directory = Path(directory)
    kfile = directory / "kustomization.yaml"
    with open(kfile) as f:
        k = yaml.safe_load(f)
    unknown = set(k) - SUPPORTED_FIELDS
    if unknown:
        raise RenderError(f"{kfile}: fields this renderer does not implement: {sorted(unknown)}")

    objects = []
    for entry in k.get("resources", []):
        path = directory / entry
        if path.is_dir():
            objects.extend(render(path))
        elif path.is_file():
            objects.extend(load_yaml_documents(path))
        else:
            raise RenderError(f"{kfile}: resource {entry} not found")

    for patch in k.get("patches", []):
        unknown = set(patch) - {"target", "path", "patch"}
        if unknown:
            raise RenderError(f"{kfile}: patch fields not implemented: {sorted(unknown)}")
        if "path" in patch:
            ops = load_yaml_documents(directory / patch["path"])[0]
        else:
            ops = yaml.safe_load(patch["patch"])
        if not isinstance(ops, list):
            raise RenderError(f"{kfile}: only JSON 6902 patches (a list of operations) are implemented")
        matched = [o for o in objects if target_matches(o, patch["target"])]
        if not matched:
            raise RenderError(f"{kfile}: patch target {patch['target']} matches nothing")
        for obj in matched:
            apply_json6902(obj, ops)

    if "namespace" in k:
        for obj in objects:
            if obj["kind"] not in CLUSTER_SCOPED:
                obj.setdefault("metadata", {})["namespace"] = k["namespace"]

    for image in k.get("images", []):
        for obj in objects:
            for container in containers_of(obj):
                if image_name(container.get("image", "")) == image["name"]:
                    container["image"] = retag(container["image"], image)
    return objects


def target_matches(obj, target):
    group, _, version = obj["apiVersion"].rpartition("/")
    checks = {
        "group": group,
        "version": version,
        "kind": obj["kind"],
        "name": obj["metadata"]["name"],
        "namespace": obj["metadata"].get("namespace"),
    }
    unknown = set(target) - set(checks)
    if unknown:
        raise RenderError(f"patch target fields not implemented: {sorted(unknown)}")
    return all(checks[key] == value for key, value in target.items())


def pod_spec_of(obj):
    """The pod spec inside a workload object, or None."""
    spec = obj.get("spec", {})
    if obj["kind"] == "Pod":
        return spec
    if obj["kind"] == "CronJob":
        spec = spec.get("jobTemplate", {}).get("spec", {})
    return spec.get("template", {}).get("spec")


def containers_of(obj):
    pod = pod_spec_of(obj)
    if not pod:
        return []
    return pod.get("initContainers", []) + pod.get("containers", [])


def image_name(ref):
    """`registry:5000/app:tag@sha256:...` -> `registry:5000/app`."""
    ref = ref.split("@", 1)[0]
    slash = ref.rfind("/")
    colon = ref.rfind(":")
    return ref[:colon] if colon > slash else ref


def retag(ref, image):
    name = image.get("newName", image_name(ref))
    if "digest" in image:
        return f"{name}@{image['digest']}"
    if "newTag" in image:
        return f"{name}:{image['newTag']}"
    rest = ref[len(image_name(ref)):]
    return name + rest


def _pointer(path):
    if not path.startswith("/"):
        raise RenderError(f"JSON pointer must start with /: {path}")
    return [p.replace("~1", "/").replace("~0", "~") for p in path[1:].split("/")]


def _parent(doc, parts):
    node = doc
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node, parts[-1]


def apply_json6902(doc, ops):
    """RFC 6902 add / remove / replace / test, in place."""
    for op in ops:
        parent, key = _parent(doc, _pointer(op["path"]))
        kind = op["op"]
        if kind == "add":
            value = copy.deepcopy(op["value"])
            if isinstance(parent, list):
                parent.insert(len(parent) if key == "-" else int(key), value)
            else:
                parent[key] = value
        elif kind == "replace":
            idx = int(key) if isinstance(parent, list) else key
            if not isinstance(parent, list) and key not in parent:
                raise RenderError(f"replace of a missing path {op['path']}")
            parent[idx] = copy.deepcopy(op["value"])
        elif kind == "remove":
            del parent[int(key) if isinstance(parent, list) else key]
        elif kind == "test":
            actual = parent[int(key)] if isinstance(parent, list) else parent.get(key)
            if actual != op["value"]:
                raise RenderError(f"test failed at {op['path']}: {actual!r} != {op['value']!r}")
        else:
            raise RenderError(f"JSON 6902 op not implemented: {kind}")
