"""docs/ci/conformance.yml works as pasted, in a user's repository.

The test builds mmtp as a wheel (not editable) from this checkout, makes a fresh virtual
environment and a toy user repository outside this one (in a temporary folder) whose package
holds its own adapter, and runs the workflow's `run:` steps, as GitHub's bash would
(`bash -eo pipefail`), in that repository with the environment's `bin/` first on PATH:

- the wheel alone (no extra) refuses `mmtp conform` with a message naming the extra;
- with the workflow's install step, a correct port passes: every step exits 0, the JUnit
  XML report is written and lists no failure or error;
- a broken port (padded lanes not masked) fails the gate step, and the JUnit report says
  which checks failed.

The only substitution is `MMTP`, the workflow's documented variable for where pip finds
mmtp (here: the wheel just built), and the matrix entry. It needs pip to reach the package
index (NumPy, SciPy, hypothesis, setuptools for the toy package): slow.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
WORKFLOW = ROOT / "docs" / "ci" / "conformance.yml"
pytestmark = pytest.mark.slow

TOY_PYPROJECT = """\
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "toyport"
version = "0.1.0"
dependencies = ["numpy"]

[tool.setuptools]
packages = ["toyport"]
"""

# The user's own adapter: their port's runtime is stood in for by the reference in float32; the
# broken one makes a classic porting mistake, treating padded lanes as present.
TOY_ADAPTER = '''\
import numpy as np
from mmtp.conformance import Adapter
from mmtp.reference import forward as runtime

KEYS = ("trajectories", "probabilities", "scores", "agent_attention", "map_attention")


class ToyPort(Adapter):
    name, version, dtype = "toy port", "0.1.0", np.float32
    capabilities = frozenset({"forward", "attention"})

    def load_weights(self, weights):
        self.weights = {k: np.asarray(v, dtype=np.float32) for k, v in weights.items()}

    def forward(self, batch):
        out = runtime(self.weights, self.prepare(batch), self.config)
        return {k: np.asarray(out[k], dtype=np.float32) for k in KEYS}

    def prepare(self, batch):
        return batch


class PaddedLanesPresent(ToyPort):
    def prepare(self, batch):
        batch = dict(batch)
        lanes = np.nan_to_num(np.asarray(batch["lanes"]), nan=0.0, posinf=0.0, neginf=0.0)
        batch["lanes"] = np.clip(lanes, -1e3, 1e3)
        batch["lane_attributes"] = np.clip(np.asarray(batch["lane_attributes"]), -1, 1)
        batch["lanes_mask"] = np.ones_like(np.asarray(batch["lanes_mask"]))
        return batch


def make_adapter(config):
    return ToyPort(config)


def make_broken_adapter(config):
    return PaddedLanesPresent(config)
'''


def workflow_steps(impl: str) -> list[tuple[str, str]]:
    """(name, script) of the job's `run:` steps, with the matrix entry filled in."""
    workflow = yaml.safe_load(WORKFLOW.read_text())
    job = workflow["jobs"]["conform"]
    assert job["strategy"]["matrix"]["impl"], "the matrix names no adapter"
    steps = []
    for step in job["steps"]:
        if "run" not in step:
            continue
        script = step["run"].replace("${{ matrix.impl }}", impl)
        assert "${{" not in script, f"step {step.get('name')!r} uses an expression the test does not fill: {script}"
        steps.append((step.get("name", "run"), script))
    return steps


def run(command, cwd, env, timeout=600):
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def junit_counts(path: Path) -> dict:
    """Test cases in a JUnit XML report, and the names of those that failed or raised."""
    counts = {"cases": 0, "failure": [], "error": []}
    for case in ET.parse(path).getroot().iter("testcase"):
        counts["cases"] += 1
        for kind in ("failure", "error"):
            if case.findall(kind):
                counts[kind].append(case.get("name"))
    return counts


def test_workflow_names_the_conformance_extra_and_the_users_adapter():
    workflow = yaml.safe_load(WORKFLOW.read_text())
    assert re.fullmatch(r"mmtp\[conformance\].*", workflow["env"]["MMTP"]), workflow["env"]
    scripts = "\n".join(script for _, script in workflow_steps("pkg.mod:factory"))
    assert 'pip install "$MMTP"' in scripts and "pip install ." in scripts
    assert "pip install -e ." not in scripts  # that installs the user's project editable, not mmtp
    assert "--junit-xml" in scripts and "--impl \"pkg.mod:factory\"" in scripts
    for impl in workflow["jobs"]["conform"]["strategy"]["matrix"]["impl"]:
        assert ":" in impl, f"{impl!r}: the matrix lists the user's own factories (package.module:factory)"


def test_workflow_as_pasted_passes_a_correct_port_and_fails_a_broken_one(tmp_path):
    # 1. mmtp as a wheel, from the files of this checkout (tracked and new, not ignored ones)
    listed = run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], ROOT, os.environ)
    assert listed.returncode == 0, listed.stderr
    source = tmp_path / "mmtp-source"
    for name in filter(None, listed.stdout.split("\0")):
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            (source / name).write_bytes((ROOT / name).read_bytes())
    built = run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                 str(tmp_path / "dist"), str(source)], tmp_path, os.environ)
    assert built.returncode == 0, built.stdout + built.stderr
    (wheel,) = (tmp_path / "dist").glob("mmtp-*.whl")

    # 2. a fresh virtual environment and the user's repository, both outside this checkout
    venv = tmp_path / "venv"
    made = run([sys.executable, "-m", "venv", str(venv)], tmp_path, os.environ)
    assert made.returncode == 0, made.stderr
    repo = tmp_path / "user-repo"
    (repo / "toyport").mkdir(parents=True)
    (repo / "pyproject.toml").write_text(TOY_PYPROJECT)
    (repo / "toyport" / "__init__.py").write_text("")
    (repo / "toyport" / "conformance_adapter.py").write_text(TOY_ADAPTER)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "MMTP_"))}
    env.update(PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}", VIRTUAL_ENV=str(venv),
               MMTP=f"mmtp[conformance] @ {wheel.as_uri()}")

    # 3. the wheel without its extra: the gate's command names the extra to install
    bare = run(["python", "-m", "pip", "install", "-q", str(wheel)], repo, env)
    assert bare.returncode == 0, bare.stdout + bare.stderr
    refused = run(["mmtp", "conform", "--impl", "reference"], repo, env)
    assert refused.returncode == 2, refused.stdout + refused.stderr
    assert "install mmtp[conformance]" in refused.stderr, refused.stderr
    assert "Traceback" not in refused.stderr

    # 4. the workflow's steps, as pasted, on the correct port
    good = "toyport.conformance_adapter:make_adapter"
    for name, script in workflow_steps(good):
        done = run(["bash", "-eo", "pipefail", "-c", script], repo, env)
        assert done.returncode == 0, f"step {name!r} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}"
    (report,) = (repo / "reports").glob("conformance-*make_adapter.xml")
    counts = junit_counts(report)
    assert counts["cases"] >= 20 and not counts["failure"] and not counts["error"], counts
    assert run(["python", "-c", "import torch"], repo, env).returncode != 0  # the gate needs no torch

    # 5. the gate step on the broken port fails the job, and its report says which checks failed
    broken = "toyport.conformance_adapter:make_broken_adapter"
    ((name, gate),) = [(n, s) for n, s in workflow_steps(broken) if "mmtp conform" in s]
    done = run(["bash", "-eo", "pipefail", "-c", gate], repo, env)
    assert done.returncode == 1, f"step {name!r} on a broken port exited {done.returncode}:\n{done.stdout}\n{done.stderr}"
    (report,) = (repo / "reports").glob("conformance-*make_broken_adapter.xml")
    counts = junit_counts(report)
    assert any(name.startswith("masking.lanes") for name in counts["failure"]), counts
