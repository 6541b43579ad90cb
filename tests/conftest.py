"""Shared fixtures: a steppable clock, the demo config; every test must leave no Python
thread of its own running."""

import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(Path(__file__).parent) not in sys.path:      # tests/peers: devices that behave like real ones
    sys.path.insert(0, str(Path(__file__).parent))


class FakeClock:
    """A clock tests step by hand (seconds); safe to read from other threads."""

    def __init__(self, t: float = 100.0):
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture(scope="session")
def cfg():
    from engine.config import load_config

    return load_config(ROOT / "config" / "default.yaml")

# threads owned by libraries that live for the whole process, not by a test
_LIBRARY_THREADS = ("pydevd", "QDBus", "asyncio_")


@pytest.fixture(autouse=True)
def no_leaked_threads():
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 2.0   # a stopped thread gets 2 s to finish joining
    while True:
        extra = [t for t in threading.enumerate()
                 if t not in before and t.is_alive() and not t.name.startswith(_LIBRARY_THREADS)]
        if not extra or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    assert not extra, f"test leaked threads: {[t.name for t in extra]}"


@pytest.fixture(autouse=True)
def cycles_collected_on_the_main_thread():
    """Once a console test made the QApplication, automatic collection is off for the rest
    of the process (console/gui_gc.py: a Qt object freed on an engine thread deadlocks);
    between tests the main thread runs the collections that are due."""
    import gc

    yield
    if not gc.isenabled():
        from console.gui_gc import collect_due

        collect_due()



def _schema_errors(value, schema, root=None, path="$"):
    """The JSON schema our schemas use: type, const, enum, required, properties,
    additionalProperties, propertyNames, items, $ref (to root's $defs), oneOf. Returns the
    problems as "path: what" lines (empty when ``value`` conforms)."""
    root = root or schema
    if "$ref" in schema:
        schema = root["$defs"][schema["$ref"].split("/")[-1]]
    if "oneOf" in schema:
        n_ok = sum(not _schema_errors(value, s, root, path) for s in schema["oneOf"])
        return [] if n_ok == 1 else [f"{path}: matches {n_ok} of oneOf"]
    py = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
          "integer": int, "number": (int, float)}
    t = schema.get("type")
    if t:
        types = [t] if isinstance(t, str) else t
        if not any(isinstance(value, py[x]) and not (x in ("integer", "number") and isinstance(value, bool))
                   for x in types):
            return [f"{path}: {value!r} is not {t}"]
    if "const" in schema and value != schema["const"]:
        return [f"{path}: {value!r} != {schema['const']!r}"]
    if "enum" in schema and value not in schema["enum"]:
        return [f"{path}: {value!r} not in {schema['enum']}"]
    errs = []
    if isinstance(value, dict):
        errs += [f"{path}: missing {k}" for k in schema.get("required", []) if k not in value]
        for k, v in value.items():
            sub = schema.get("properties", {}).get(k, schema.get("additionalProperties"))
            if isinstance(sub, dict):
                errs += _schema_errors(v, sub, root, f"{path}.{k}")
        if "propertyNames" in schema:
            errs += [f"{path}: key {k}" for k in value if k not in schema["propertyNames"]["enum"]]
    if isinstance(value, list) and isinstance(schema.get("items"), dict):
        for i, v in enumerate(value):
            errs += _schema_errors(v, schema["items"], root, f"{path}[{i}]")
    return errs


@pytest.fixture(scope="session")
def schema_errors():
    """``schema_errors(obj, schema_dict)``: the list of ways ``obj`` breaks the schema."""
    return _schema_errors


@pytest.fixture(scope="session")
def check_schema():
    """``check_schema(obj, "name")``: assert ``obj`` follows resources/schemas/name.schema.json."""
    import json

    def check(obj, name):
        schema = json.loads((ROOT / "resources" / "schemas" / f"{name}.schema.json").read_text())
        errs = _schema_errors(obj, schema)
        assert not errs, errs
    return check
