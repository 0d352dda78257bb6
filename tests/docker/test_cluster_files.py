"""The cluster image and job: the Dockerfile is the pinned Ray's official image, docker/rayjob.yaml parses as a
KubeRay RayJob of that image, its entrypoint parses with curate's own parser, and the README shows that command.

(Docker cannot pull images on the test machines, so the image itself is not built here.)
"""

import re
import shlex
from pathlib import Path

import yaml

from curation.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def _pinned_ray() -> str:
    m = re.search(r'"ray\[[a-z,]+\]==([0-9.]+)"', (ROOT / "pyproject.toml").read_text())
    assert m, "pyproject.toml pins ray"
    return m.group(1)


def _image_tag() -> str:
    m = re.search(r"docker build -f docker/Dockerfile -t (\S+) \.", (ROOT / "docker" / "Dockerfile").read_text())
    assert m, "docker/Dockerfile's header shows its build command"
    return m.group(1)


def _job() -> dict:
    return yaml.safe_load((ROOT / "docker" / "rayjob.yaml").read_text())


def _pods(job: dict) -> list[dict]:
    spec = job["spec"]["rayClusterSpec"]
    return [spec["headGroupSpec"]["template"]["spec"]] + [g["template"]["spec"] for g in spec["workerGroupSpecs"]]


def test_dockerfile_is_the_official_image_of_the_pinned_ray():
    froms = re.findall(r"^FROM\s+(\S+)", (ROOT / "docker" / "Dockerfile").read_text(), flags=re.M)
    assert froms == [f"rayproject/ray:{_pinned_ray()}-py311-cpu"]


def test_rayjob_parses_and_names_the_image_and_the_pinned_ray():
    job = _job()
    assert job["apiVersion"] == "ray.io/v1" and job["kind"] == "RayJob"
    assert job["spec"]["rayClusterSpec"]["rayVersion"] == _pinned_ray()
    images = [c["image"] for pod in _pods(job) for c in pod["containers"]]
    assert len(images) >= 2 and set(images) == {_image_tag()}


def test_rayjob_entrypoint_parses_with_curates_parser_and_its_paths_are_mounted_everywhere():
    job = _job()
    argv = shlex.split(job["spec"]["entrypoint"])
    assert argv[0] == "curate"
    args = build_parser().parse_args(argv[1:])  # argparse exits (the test fails) on anything it does not take
    assert args.cmd == "run" and args.fn.__name__ == "cmd_run"
    for pod in _pods(job):
        mounts = [m["mountPath"] for c in pod["containers"] for m in c.get("volumeMounts", [])]
        for path in (args.input, args.output):
            assert any(path.startswith(m.rstrip("/") + "/") for m in mounts), (path, mounts)


def test_every_pod_reads_the_storage_secret_and_none_needs_it():
    """Object-storage credentials reach every pod's environment (the driver's and each worker's own reads and
    writes) from one Secret, and a cluster on a shared volume starts without it."""
    for pod in _pods(_job()):
        for c in pod["containers"]:
            refs = [e["secretRef"] for e in c.get("envFrom", []) if "secretRef" in e]
            assert refs == [{"name": "curation-storage", "optional": True}], c["name"]


def test_readme_cluster_section_shows_the_jobs_command_and_the_image():
    readme = (ROOT / "README.md").read_text()
    entry = " ".join(shlex.split(_job()["spec"]["entrypoint"]))
    submits = [" ".join(shlex.split(line.split(" -- ", 1)[1])) for line in readme.splitlines()
               if line.startswith("ray job submit") and " -- " in line]
    assert entry in submits, "the README's `ray job submit` line runs the RayJob's entrypoint"
    assert f"-t {_image_tag()}" in readme and "docker/rayjob.yaml" in readme
