"""``cdpr-dq demo`` (short run, bounds hold, outputs written) and ``cdpr-dq report``."""

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from cdpr_dq import bag
from cdpr_dq.cli import demo, main, report


@pytest.fixture(scope='module')
def demo_run(tmp_path_factory):
    """Run a 3 s demo; return (exit code, stdout, output directory)."""
    root = tmp_path_factory.mktemp('demo')
    out = root / 'run'
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        code = main(['demo', '--duration', '3', '--output-dir', str(out)])
    return code, buffer.getvalue(), out


def test_demo_runs_and_its_bounds_hold(demo_run):
    code, stdout, out = demo_run
    assert code == 0, stdout
    assert 'demo: all bounds hold' in stdout
    for label in ('poses estimated', 'position error RMS / max', 'orientation error RMS / max',
                  'solve time median / p99', 'iterations mean / max'):
        assert label in stdout
    assert sorted(p.name for p in out.iterdir()) == ['bag', 'demo.png', 'summary.txt']
    assert (out / 'demo.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert not [p for p in out.parent.iterdir() if p.name.startswith('.')]
    # Recompute the errors from the recorded bag independently of the demo's own numbers.
    estimated = report.read_poses(out / 'bag', '/pose')
    truth = report.read_poses(out / 'bag', '/true_pose')
    cable_states = bag.read_joint_states(out / 'bag', '/cable_states')
    assert len(estimated.stamps) >= 0.9 * len(cable_states) > 150
    truth_by_stamp = dict(zip(truth.stamps.tolist(), truth.positions))
    errors = [np.linalg.norm(p - truth_by_stamp[s])
              for s, p in zip(estimated.stamps.tolist(), estimated.positions)]
    assert np.sqrt(np.mean(np.square(errors))) * 1e3 <= demo.BOUNDS['position error RMS (mm)']
    assert max(errors) * 1e3 <= demo.BOUNDS['position error max (mm)']


def test_demo_bag_replays_and_reports(demo_run, tmp_path, capsys, request):
    _, _, out = demo_run
    params = Path(request.config.rootpath) / 'config' / 'lab_frame.yaml'
    replayed = tmp_path / 'replayed'
    assert main(['replay', str(out / 'bag'), '--output', str(replayed), '--params',
                 str(params)]) == 0
    plot = tmp_path / 'report.png'
    assert main(['report', str(replayed), '--truth', str(out / 'bag'), '--plot',
                 str(plot)]) == 0
    text = capsys.readouterr().out
    assert 'position error RMS / max' in text and plot.read_bytes()[:4] == b'\x89PNG'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['replayed', 'report.png']


def test_demo_and_report_refuse_bad_arguments(demo_run, tmp_path, capsys):
    _, _, out = demo_run
    assert main(['demo', '--output-dir', str(out), '--duration', '1']) == 2
    assert 'exists' in capsys.readouterr().err
    assert main(['demo', '--duration', '0', '--output-dir', str(tmp_path / 'x')]) == 2
    assert '--duration' in capsys.readouterr().err
    assert main(['report', str(tmp_path / 'nothing'), '--plot', str(tmp_path / 'a.png')]) == 2
    assert 'no such file' in capsys.readouterr().err
    assert main(['report', str(out / 'bag'), '--plot', str(tmp_path / 'a.txt')]) == 2
    assert '.png' in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_bounds_check_reports_each_violation():
    values = {name: bound * 2 for name, bound in demo.BOUNDS.items()}
    values['coverage'] = 0.5
    problems = demo.check(values)
    assert len(problems) == len(demo.BOUNDS) + 1
    values = {name: bound / 2 for name, bound in demo.BOUNDS.items()}
    values['coverage'] = 1.0
    assert demo.check(values) == []
