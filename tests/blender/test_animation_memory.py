"""Issue 11, animation memory: an animation render of a time series keeps the process's
memory flat (the frame cache holds a few frames, each frame's grid is freed). Runs
tools/animation_memory.py (the recorder the animation-memory benchmark prints) in its own
process, so nothing of the test session counts."""
import json
import subprocess
import sys
from pathlib import Path

RECORDER = Path(__file__).resolve().parents[2] / "tools" / "animation_memory.py"


def test_rss_stays_flat_over_an_animation_render(tmp_path):
    out = tmp_path / "rss.json"
    run = subprocess.run([sys.executable, str(RECORDER), "--frames", "40", "--count", "50000", "--json", str(out)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(out.read_text())
    rss = result["rss_mib"]
    print(f"RSS frame 10 {rss[9]:.1f} MiB, frame 40 {rss[-1]:.1f} MiB, growth {100 * result['growth']:+.2f} %")
    assert len(rss) == 40
    # keeping every decoded frame (the old cache) grew about 1.4 MiB a frame here: +11 %
    assert result["growth"] < 0.05
    assert result["cache"]["entries"] <= 4
