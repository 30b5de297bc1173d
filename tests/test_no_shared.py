"""The test suite reads nothing outside the repository: every reference it needs ships in tests/data/."""

import re
from pathlib import Path

TESTS = Path(__file__).resolve().parent
# a path into a directory beside the clone: a parent's folder of that name, an absolute path ending in it, the name
# as a path component in os.path.join / pathlib, or a walk up from tests/ past the repository root
OUTSIDE = re.compile(r"\.\./shared|/shared\b|[\"']shared[\"']|parents\[[2-9]\]")


def test_no_test_reads_the_shared_directory_beside_the_clone():
    offenders = []
    for path in sorted(TESTS.rglob("*.py")):
        if path == Path(__file__).resolve():  # this file names the patterns
            continue
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if OUTSIDE.search(line):
                offenders.append(f"{path.relative_to(TESTS)}:{i}: {line.strip()}")
    assert not offenders, "tests must read only files of the repository (tests/data/):\n" + "\n".join(offenders)


def test_reference_frames_ship_with_the_tests():
    names = {p.name for p in (TESTS / "data" / "reference").glob("*.png")}
    assert {"pendulum_init.png", "cheetah_init.png", "map_view.png"} <= names
    assert {f"fpv_start_{h}.png" for h in ("east", "north", "south", "west")} <= names
