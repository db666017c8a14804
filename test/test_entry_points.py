"""Every entry point refuses bad input as a new user would meet it: a non-zero exit, no
traceback, one line that names the problem, and nothing half-written.

Each case runs the command in its own process (``python -m`` of the command's module, or
the ``mapper`` console script) on inputs made here: missing, empty, truncated, random and
foreign files, a folder where a file belongs, a folder that is not a dataset, nonsense
values and unknown flags. The unknown ROS parameter is not refused (a ROS node keeps
running): the node says so once, naming the nearest parameter it has.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from ros_harness import console_script, launched, process_env, wait_until

#: The file and folder names a case's arguments use, in braces (``{random}``).
INPUT_NAMES = ("missing", "empty", "random", "truncated", "foreign", "folder", "not_a_dataset")


@dataclass(frozen=True)
class Case:
    """One command on one bad input, and what its one line must name."""

    name: str
    command: tuple[str, ...]
    names: str

    def argv(self, inputs: dict[str, Path]) -> list[str]:
        """The command line: ``python -m`` of a module, else the console script so named."""
        program, *rest = (part.format(**inputs) for part in self.command)
        if "." in program:
            return [sys.executable, "-m", program, *rest]
        return [console_script(program), *rest]


BAG = "maptr_ros.bag.cli"
EVAL = "maptr_ros.evaluation.cli"
CASES = (
    Case("checkpoint: random bytes", ("maptr_ros.export", "--checkpoint", "{random}", "--onnx", "{out}"), "{random}: not a maptr_ros checkpoint"),  # noqa: E501
    Case("checkpoint: empty", ("maptr_ros.export", "--checkpoint", "{empty}", "--onnx", "{out}"), "the file is empty"),  # noqa: E501
    Case("checkpoint: truncated", ("maptr_ros.export", "--checkpoint", "{truncated}", "--onnx", "{out}"), "truncated or corrupt"),  # noqa: E501
    Case("checkpoint: foreign global", ("maptr_ros.export", "--checkpoint", "{foreign}", "--onnx", "{out}"), "argparse.Namespace"),  # noqa: E501
    Case("checkpoint: a folder", ("maptr_ros.bench.inference", "--checkpoint", "{folder}"), "{folder} is a folder"),  # noqa: E501
    Case("bag offline: random checkpoint", (BAG, "offline", "{folder}", "--checkpoint", "{random}", "--out", "{out}"), "{random}"),  # noqa: E501
    Case("convert: random official", ("maptr_ros.convert_official", "{random}", "--out", "{out}"), "cannot read {random}"),  # noqa: E501
    Case("convert --check: missing inputs", ("maptr_ros.convert_official", "--check", "{missing}", "--inputs", "{missing}", "--reference", "{missing}"), "{missing}"),  # noqa: E501
    Case("train: missing dataroot", ("maptr_ros.training.cli", "--dataroot", "{missing}", "--out", "{out}"), "{missing}"),  # noqa: E501
    Case("bag convert: missing dataroot", (BAG, "convert", "--dataroot", "{missing}", "--version", "v1.0-mini", "--out", "{out}"), "{missing}"),  # noqa: E501
    Case("bag convert: not a dataset", (BAG, "convert", "--dataroot", "{not_a_dataset}", "--version", "v1.0-mini", "--out", "{out}"), "{not_a_dataset}"),  # noqa: E501
    Case("bag render: missing bags", (BAG, "render", "{missing}", "--bag", "{missing}", "--out", "{out}"), "{missing}"),  # noqa: E501
    Case("bag regress: empty file", (BAG, "regress", "{empty}", "--gt", "{empty}"), "{empty}"),
    Case("bag offline: nonsense threshold", (BAG, "offline", "{folder}", "--out", "{out}", "--score-threshold", "high"), "--score-threshold"),  # noqa: E501
    Case("gt: not a dataset", ("maptr_ros.data.cli", "--dataroot", "{not_a_dataset}", "--version", "v1.0-mini", "--out", "{out}"), "{not_a_dataset}"),  # noqa: E501
    Case("synth: nonsense count", ("maptr-synth", "--out", "{out}", "--scenes", "0"), "--scenes"),
    Case("eval: empty results", (EVAL, "--pred", "{empty}", "--gt", "{empty}", "--json", "{out}"), "{empty}"),  # noqa: E501
    Case("eval: folder as results", (EVAL, "--pred", "{folder}", "--gt", "{folder}"), "{folder}"),
    Case("eval: unknown flag", (EVAL, "--pred", "{empty}", "--gt", "{empty}", "--bogus"), "--bogus"),  # noqa: E501
    Case("compare: missing files", ("maptr_ros.evaluation.compare", "a={missing}", "--gt", "{missing}"), "{missing}"),  # noqa: E501
    Case("mapper: unknown flag", ("mapper", "--bogus-flag"), "--bogus-flag"),
    Case("mapper: nonsense threshold", ("mapper", "--ros-args", "-p", "score_threshold:=5.0"), "score_threshold"),  # noqa: E501
    Case("mapper: truncated checkpoint", ("mapper", "--ros-args", "-p", "checkpoint:={truncated}"), "{truncated}: not a maptr_ros checkpoint"),  # noqa: E501
)  # fmt: skip


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory, small_checkpoint: Path) -> dict[str, Path]:
    """The bad inputs, by name (``INPUT_NAMES``)."""
    root = tmp_path_factory.mktemp("bad_inputs")
    made = {name: root / f"{name}.pt" for name in INPUT_NAMES}
    made["empty"].write_bytes(b"")
    made["random"].write_bytes(os.urandom(4096))
    made["truncated"].write_bytes(small_checkpoint.read_bytes()[:2000])
    payload = torch.load(small_checkpoint, weights_only=True)
    payload["args"] = argparse.Namespace(lr=1e-3)  # a global torch will not load
    torch.save(payload, made["foreign"])
    made["folder"] = root / "folder"
    made["folder"].mkdir()
    made["not_a_dataset"] = root / "not_a_dataset"
    (made["not_a_dataset"] / "v1.0-mini").mkdir(parents=True)
    return made


def refusal_lines(stderr: str) -> list[str]:
    """The non-empty lines of stderr, less argparse's usage block (``usage:`` and its
    indented continuation lines) that comes before its one error line."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    if lines and lines[0].startswith("usage:"):
        lines.pop(0)
        while lines and lines[0].startswith(" "):
            lines.pop(0)
    return lines


@pytest.mark.parametrize("case", CASES, ids=[case.name for case in CASES])
def test_bad_input_is_refused_in_one_line(case: Case, inputs: dict[str, Path], tmp_path: Path):
    out = tmp_path / "out"
    names = {**{k: str(v) for k, v in inputs.items()}, "out": str(out)}
    result = subprocess.run(
        case.argv(names), capture_output=True, text=True, timeout=300, env=process_env()
    )
    assert result.returncode != 0, result.stdout + result.stderr
    assert "Traceback" not in result.stderr + result.stdout
    assert "weights_only" not in result.stderr
    lines = refusal_lines(result.stderr)
    assert len(lines) == 1, result.stderr
    assert "error" in lines[0] and case.names.format(**names) in lines[0], lines[0]
    assert not out.exists(), f"{out} was written"


def test_mapper_names_an_unknown_parameter_once(small_checkpoint: Path, tmp_path: Path):
    log = tmp_path / "mapper.log"
    command = [
        console_script("mapper"), "--ros-args", "-p", f"checkpoint:={small_checkpoint}",
        "-p", "device:=cpu", "-p", "precision:=fp32", "-p", "scoer_threshold:=0.5",
    ]  # fmt: skip
    with launched(command, log) as process:
        # The warning comes before the model loads; "mapper ready" after it, so once the
        # node is ready every warning it would give about its parameters is in the log.
        wait_until(lambda: "mapper ready" in log.read_text(), 240.0, "mapper ready")
        assert process.poll() is None  # not refused: the node runs
    text = log.read_text()
    warnings = [line for line in text.splitlines() if "unknown parameter" in line]
    expected = "unknown parameter 'scoer_threshold' (did you mean 'score_threshold'?); ignored"
    assert len(warnings) == 1 and expected in warnings[0], text
    assert "WARN" in warnings[0] and "Traceback" not in text
