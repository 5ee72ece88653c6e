"""The known-answer check of every render program (kernels/self_check.py): it passes on this
device for every kernel and support layout, and a program that computes other sums than the
ones asked for is caught: refused on a device chosen automatically (passed over afterwards),
used with a warning on a device named outright."""
import numpy as np
import pytest

import kernels.device as device
from kernels import self_check
from kernels.renderer import Renderer
from kernels.scene import make_particle_set
from kernels.sph import KERNELS


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("own_supports", [False, True])
def test_every_render_program_passes_on_this_device(renderer, kernel, own_supports):
    program = renderer._program(kernel, own_supports)         # checked at its first use
    assert self_check._checked[id(program)] == (program, "")
    assert self_check.sums_failure(renderer, program, kernel, own_supports) == ""
    assert not device.check_failure(renderer.device)


def test_the_known_answers_are_right_and_every_item_of_a_work_group_is_compared(renderer):
    """The brute force is the check's answer: the densities are those of the check's own
    particles (not zero everywhere), at points over the whole box and in 16 work-groups."""
    particles = self_check.check_cloud("CUBIC_SPLINE", False)
    grid = renderer.prepare(particles)
    try:
        points, rho, attr, grad = self_check._known_answers("CUBIC_SPLINE", False, grid)
        assert len(points) == self_check.CHECK_POINTS == 16 * 64
        assert (rho[:, 0] > 0).mean() > 0.2 and (rho[:, 1] > 0).mean() > 0.2 and (rho[:, :2] == 0).all(axis=1).any()
        assert ((rho[:, 0] > 0) & (rho[:, 1] > 0)).any()         # where the phases meet
        assert (attr < 0).any() and (attr > 0).any()             # the attribute's weights are read
        ours, ours_attr, ours_grad = renderer.evaluate(grid, points)
        assert np.allclose(ours, rho, rtol=1e-4, atol=1e-4 * rho.max())
        assert np.allclose(ours_attr, attr, rtol=1e-4, atol=1e-4 * np.abs(attr).max())
        assert np.abs(grad).max() > 0 and np.allclose(ours_grad[:, :2], grad, atol=1e-3 * np.abs(grad).max())
    finally:
        grid.release()


@pytest.fixture
def no_failures(monkeypatch):
    """Failures recorded and checks made in the test are forgotten after it (the suite's device
    stays usable, and the test can run again in the same process)."""
    monkeypatch.setattr(device, "_failed_checks", {})
    monkeypatch.setattr(self_check, "_checked", dict(self_check._checked))
    monkeypatch.setattr(self_check, "_warned", set())


def test_a_program_with_other_sums_is_refused_then_passed_over(renderer, no_failures, capsys):
    """A render program built for Epanechnikov's kernel where the cubic spline's sums are asked
    for stands in for a miscompiling driver: its first use raises CheckFailed (an
    OpenCLUnavailable, which the engine reports as the frame's error) naming the device and
    what is wrong, and the device is passed over by the automatic choice from then on; named
    outright, the same program is used with a warning."""
    # a define of its own: not the program the Epanechnikov renders build (and check as such)
    wrong = Renderer(renderer.device, defines={"KERNEL_CUBIC": 0, "SELF_CHECK_TEST": 1})
    ps = make_particle_set(np.random.default_rng(1).uniform(0, 1, (500, 3)), 0.2)
    with pytest.raises(self_check.CheckFailed) as failed:
        wrong.prepare(ps)                                     # its rest densities use the program
    assert isinstance(failed.value, device.OpenCLUnavailable)
    text = str(failed.value)
    assert renderer.device.label in text and "SPH densities wrong" in text and "by name" in text
    assert "SPH densities wrong" in device.check_failure(renderer.device)
    row = next(r for r in device.list_devices() if tuple(r[:2]) == renderer.device.key)
    assert "self-check" in device.known_wrong(row)
    other = (99, 0, "Another driver", "another-device", False)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(device, "compile_failure", lambda r: "")
        assert device._first_that_compiles([row, other]) == other
        with pytest.raises(device.OpenCLUnavailable, match="by name"):
            device._first_that_compiles([row])
    # the right programs of the same device are still right, and are not refused
    assert renderer._program("CUBIC_SPLINE") is not None
    # named outright: used, with the warning, once per program
    named = Renderer(renderer.device, defines={"KERNEL_CUBIC": 0, "SELF_CHECK_TEST": 1})
    named.named = True
    capsys.readouterr()
    grid = named.prepare(ps)
    named.prepare(ps).release()
    grid.release()
    err = capsys.readouterr().err
    assert err.count("failed the add-on's self-check") == 1 and "images may be wrong" in err
    assert "SPH densities wrong" in device.check_failure(renderer.device)    # recorded: not chosen automatically


def test_a_preference_names_a_device_unless_it_is_gpu_or_cpu(monkeypatch):
    monkeypatch.delenv(device.ENV_DEVICE, raising=False)
    assert not device.names_a_device(None) and not device.names_a_device("gpu") and not device.names_a_device(" CPU ")
    assert device.names_a_device("0:0") and device.names_a_device("pthread")
    monkeypatch.setenv(device.ENV_DEVICE, "intel")
    assert device.names_a_device(None) and not device.names_a_device("gpu")
    monkeypatch.setenv(device.ENV_DEVICE, "gpu")
    assert not device.names_a_device(None)


def test_a_renderer_on_a_given_device_is_automatic_unless_told(renderer):
    """The next frame's worker (render_engine/next_frame.py) renders on the main renderer's
    device with its own queue: it takes the main renderer's ``named``, so a failed check is
    refused or warned about as the frame's own renderer would."""
    assert not Renderer(renderer.device).named
    assert Renderer(renderer.device.with_own_queue(), named=True).named
    assert renderer.device.with_own_queue().key == renderer.device.key


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("own_supports", [False, True])
def test_every_interior_cache_program_passes_on_this_device(renderer, kernel, own_supports):
    """The interior cache's program (cache.cl, built per kernel and support layout) is checked
    too, at its first use: the bulk block's cached vertices against reference.sums."""
    from kernels.cache import build_interior_cache, read_cache
    from kernels.device import build_program
    particles = self_check.bulk_block(kernel, own_supports)
    grid = renderer.prepare(particles, kernel)
    try:
        defines = renderer.cache_defines(grid)
        program = build_program(renderer.device, "cache", defines)
        assert self_check._checked[id(program)] == (program, "")
        assert self_check.cache_failure(renderer, defines, kernel, own_supports) == ""
        build_interior_cache(grid, defines, 2)
        values, _ = read_cache(grid)
        assert (values[:, 3] >= 0).sum() > 100         # the check compares that many vertices' sums
    finally:
        grid.release()


def test_an_interior_cache_program_with_other_sums_is_refused(renderer, no_failures):
    """A cache program built for Epanechnikov's kernel over a cubic spline grid stands in for a
    driver that miscompiles cache.cl: Fast's and Quality's cache is refused before it is built."""
    wrong = Renderer(renderer.device, defines={"KERNEL_CUBIC": 0, "SELF_CHECK_TEST": 2})
    grid = renderer.prepare(self_check.bulk_block("CUBIC_SPLINE", False))
    try:
        with pytest.raises(self_check.CheckFailed, match="interior cache values wrong"):
            wrong.cache_defines(grid)
        assert "interior cache values wrong" in device.check_failure(renderer.device)
    finally:
        grid.release()


def test_every_interior_cache_the_add_on_builds_takes_checked_defines():
    """The add-on's builders of the interior cache (a frame, its motion-blurred passes, the
    viewport's worker, the next frame's worker) take its defines from Renderer.cache_defines,
    the check's door: a call that made them itself would use an unchecked program."""
    import re
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    calls = {}
    for path in [root / "kernels" / "renderer.py", *sorted((root / "render_engine").glob("*.py"))]:
        for match in re.finditer(r"build_interior_cache\(\s*([^\n]*)", path.read_text()):
            calls.setdefault(path.name, []).append(match.group(1))
    assert sorted(calls) == ["next_frame.py", "renderer.py", "viewport.py"], calls
    assert all(len(found) >= 1 for found in calls.values()) and len(calls["renderer.py"]) == 2
    assert all(".cache_defines(grid)" in args for found in calls.values() for args in found), calls
