"""House rules that keep the layers and the reason codes honest."""

import ast
import re
from pathlib import Path

from schemas.reasons import REASONS

REPO = Path(__file__).resolve().parents[1]
RAY_ONLY = REPO / "curation" / "engine" / "driver.py"
CORE = [p for p in (REPO / "curation").rglob("*.py") if p != RAY_ONLY]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_only_the_driver_imports_ray():
    offenders = [str(p.relative_to(REPO)) for p in CORE if "ray" in _imports(p)]
    assert not offenders, f"only curation/engine/driver.py may import ray: {offenders}"


def test_generator_imports_schemas_never_curation():
    """pipelines/ shares only the contract package with the funnel: schemas/ (shards, reason codes, the
    config mechanism) and third-party libraries, never curation (statically, at any depth of a file)."""
    offenders = {str(p.relative_to(REPO)): sorted(n) for p in (REPO / "pipelines").rglob("*.py")
                 if (n := _imports(p) & {"curation"} | {m for m in _dynamic_imports(p) if m.split(".")[0] == "curation"})}
    assert not offenders, f"pipelines/ may import schemas and third-party libraries only: {offenders}"
    shared = {str(p.relative_to(REPO)): sorted(n) for p in (REPO / "schemas").rglob("*.py")
              if (n := _imports(p) & {"curation", "pipelines"})}
    assert not shared, f"schemas/ is the contract both sides import; it imports neither: {shared}"


def _dynamic_imports(path: Path) -> set[str]:
    """Module names given as string literals to importlib.import_module / __import__."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in ("import_module", "__import__"):
                names.add(node.args[0].value)
    return names


def test_config_fingerprint_of_the_default_config_is_pinned():
    """Existing output folders resume only while the same config gives the same fingerprint: a change to the
    config mechanism (schemas.config) or to curation.config must leave this value alone. Change it only with a
    deliberate change of a default, the schema version or the package version (and say so). Last changed by
    the key canonicalize.origin_base (the file's origin as evidence of its up; default true)."""
    from curation.config import RunConfig, fingerprint, load_config

    assert fingerprint(RunConfig()) == "4d18edee7b3560ac"
    assert fingerprint(load_config(REPO / "configs" / "default.yaml")) == "4d18edee7b3560ac"
    assert fingerprint(load_config(None, ["engine.num_workers=3", "vlm.concurrency=2"])) == "4d18edee7b3560ac"
    assert fingerprint(load_config(None, ["repair.resolution=128", "canonicalize.enabled=true",
                                          "engine.in_process=true"])) == "af67c75098b001b0"


def test_every_reason_code_in_the_source_is_documented():
    reject_calls = re.compile(r"""(?:Reject|decide)\(\s*["']([a-z_.]+)["']""")
    missing = {}
    for p in (REPO / "curation").rglob("*.py"):
        for m in reject_calls.finditer(p.read_text()):
            if m.group(1) not in REASONS:
                missing[m.group(1)] = str(p.relative_to(REPO))
    assert not missing, f"reason codes used but not in schemas/reasons.py: {missing}"


def test_reason_codes_are_dotted_and_described():
    for code, meaning in REASONS.items():
        assert re.fullmatch(r"[a-z]+(\.[a-z_]+)+", code), code
        assert meaning and len(meaning) < 200, code


def test_importing_packages_does_no_work():
    for pkg in ("curation", "schemas", "pipelines"):
        src = (REPO / pkg / "__init__.py").read_text()
        tree = ast.parse(src)
        for node in tree.body:
            assert isinstance(node, (ast.Expr, ast.Assign, ast.ImportFrom, ast.Import)), (pkg, ast.dump(node)[:80])


def test_data_format_doc_is_generated_from_the_schemas():
    from schemas.docs import render

    doc = (REPO / "docs" / "data-format.md").read_text()
    assert doc == render(), "docs/data-format.md is stale: run `python -m schemas.docs > docs/data-format.md`"


def test_default_config_file_lists_every_key_with_its_default():
    from curation.config import RunConfig, dump_yaml, load_config

    text = (REPO / "configs" / "default.yaml").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#")) + "\n"
    assert body == dump_yaml(RunConfig()), "configs/default.yaml is stale: run `curate config > configs/default.yaml`"
    assert load_config(REPO / "configs" / "default.yaml") == RunConfig()
