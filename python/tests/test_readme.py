"""The README's `python -c` examples run as written."""

import pathlib
import re
import subprocess
import sys

README = pathlib.Path(__file__).resolve().parents[2] / "README.md"


def test_readme_python_examples_run():
    text = README.read_text()
    examples = re.findall(r'^python -c "(.*)"\s*$', text, flags=re.M)
    assert len(examples) >= 2
    for code in examples:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, f"{code}\n{out.stderr}"
        assert out.stdout.strip(), code
