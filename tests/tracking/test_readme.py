"""The README's "Your own data" commands run as written (slow: four CLI processes)."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_your_own_data_commands_run(tmp_path):
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Your own data"):]
    block = re.search(r"```bash\n(.*?)```", section, flags=re.S).group(1)
    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    bin_dir = Path(sys.executable).parent
    for line in block.strip().splitlines():
        cmd = line.split("#")[0].split()
        if cmd[0] == "manipgraph":
            cmd = [sys.executable, "-c", "from manipgraph.cli import main; main()", *cmd[1:]]
        else:
            cmd[0] = str(bin_dir / cmd[0])
        proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                              env={"HOME": str(tmp_path), "PATH": str(bin_dir)})
        assert proc.returncode == 0, f"{line}\n{proc.stderr}"
    assert (tmp_path / "runs" / "can-20-track" / "smoothed.tum").exists()
    assert (tmp_path / "runs" / "rubiks-3-track" / "smoothed.tum").exists()
