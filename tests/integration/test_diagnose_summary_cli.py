"""``rig diagnose --summary`` as a user runs it: bad input is one line and exit 2."""

import subprocess
import sys


def rig(*args):
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=300)


def test_summary_bad_input_is_one_clear_line(tmp_path):
    bad = tmp_path / "s.csv"
    bad.write_text("frequency_hz,command_pct,peak_bias_gain,uncertainty\n5,100,0.3,-1\n20,20,0.2,0.1\n")
    for args, needle in [(("--summary", str(bad)), "uncertainty must be > 0"),
                         (("--summary", str(tmp_path / "missing.csv")), "missing.csv"),
                         ((), "give a sweep folder DIR or --summary"),
                         ((str(tmp_path), "--summary", str(bad)), "not both")]:
        r = rig("diagnose", *args)
        assert r.returncode == 2, (args, r.stderr)
        assert needle in r.stderr and "Traceback" not in r.stderr
