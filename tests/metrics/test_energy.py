"""EnergyMeter: RAPL on a fake sysfs, NVML with a fake module, the CPU estimate, auto's order."""

from __future__ import annotations

import sys
import time
import types
from pathlib import Path

import pytest

from vlmvac.metrics.energy import EnergyMeter, _Rapl, rapl_package_zones


def make_zone(root: Path, name: str, label: str, energy: int, max_uj: int = 10**9) -> Path:
    d = root / name
    d.mkdir(parents=True)
    (d / "name").write_text(label + "\n")
    (d / "energy_uj").write_text(f"{energy}\n")
    (d / "max_energy_range_uj").write_text(f"{max_uj}\n")
    return d


def set_energy(zone: Path, value: int) -> None:
    (zone / "energy_uj").write_text(f"{value}\n")


@pytest.fixture
def sysfs(tmp_path: Path) -> Path:
    root = tmp_path / "powercap"
    make_zone(root, "intel-rapl:0", "package-0", 1_000_000)
    make_zone(root, "intel-rapl:0:0", "core", 5_000)  # subzone: part of package-0 already
    make_zone(root, "intel-rapl:1", "psys", 7_000)  # platform domain: overlaps packages
    make_zone(root, "intel-rapl:2", "package-1", 999_500_000)
    return root


def test_rapl_package_zones_only(sysfs: Path) -> None:
    assert [p.name for p in rapl_package_zones(sysfs)] == ["intel-rapl:0", "intel-rapl:2"]


def test_rapl_sums_packages_and_unwraps(sysfs: Path) -> None:
    with EnergyMeter("rapl", rapl_root=sysfs) as m:
        set_energy(sysfs / "intel-rapl:0", 4_000_000)  # +3 J
        set_energy(sysfs / "intel-rapl:2", 1_500_000)  # wrapped at 1e9 uJ: +2 J
        set_energy(sysfs / "intel-rapl:0:0", 10**8)  # ignored subzone
        set_energy(sysfs / "intel-rapl:1", 10**8)  # ignored psys
    assert m.source == "rapl"
    assert m.joules == pytest.approx(5.0)
    assert m.seconds > 0


def test_rapl_poll_unwraps_repeated_wraps(tmp_path: Path) -> None:
    zone = make_zone(tmp_path, "intel-rapl:0", "package-0", 900, max_uj=1000)
    rapl = _Rapl(tmp_path)
    for value in (100, 800, 300):  # +200 (wrap), +700, +500 (wrap)
        set_energy(zone, value)
        rapl.poll()
    assert rapl.stop(1.0)[0] == pytest.approx(1400 / 1e6)


class FakeNvml(types.ModuleType):
    """Two GPUs: GPU 0 has the mJ energy counter, GPU 1 only reports power."""

    class NVMLError(Exception):
        pass

    def __init__(self, count: int = 2, fail_init: bool = False) -> None:
        super().__init__("fake_pynvml")
        self.count, self.fail_init = count, fail_init
        self.energy_mj = [10_000, None]
        self.power_mw = [50_000, 30_000]
        self.inited = 0

    def nvmlInit(self) -> None:
        if self.fail_init:
            raise self.NVMLError("driver not loaded")
        self.inited += 1

    def nvmlShutdown(self) -> None:
        self.inited -= 1

    def nvmlDeviceGetCount(self) -> int:
        return self.count

    def nvmlDeviceGetHandleByIndex(self, i: int) -> int:
        return i

    def nvmlDeviceGetTotalEnergyConsumption(self, h: int) -> int:
        if self.energy_mj[h] is None:
            raise self.NVMLError("Not Supported")
        return self.energy_mj[h]

    def nvmlDeviceGetPowerUsage(self, h: int) -> int:
        return self.power_mw[h]


def test_nvml_counter_minus_idle(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0")
    nv = FakeNvml()
    with EnergyMeter("nvml", nvml=nv) as m:
        nv.energy_mj[0] += 300_000  # 300 J used during the block
        time.sleep(0.05)
    assert m.source == "nvml"
    assert m.idle_watts == pytest.approx(50.0)
    assert m.gross_joules == pytest.approx(300.0)
    assert m.joules == pytest.approx(300.0 - 50.0 * m.seconds)
    assert nv.inited == 0  # shut down again


def test_nvml_sampling_fallback(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "1")  # the GPU without an energy counter
    nv = FakeNvml()
    with EnergyMeter("nvml", nvml=nv, sample_interval=0.01) as m:
        nv.power_mw[1] = 130_000  # 100 W above idle
        time.sleep(0.3)
    assert m.idle_watts == pytest.approx(30.0)
    # the first sample interval ramps from idle, so a little under 100 W x seconds
    assert 0.5 * 100 * m.seconds < m.joules <= 100 * m.seconds + 1e-6


def test_nvml_uses_all_visible_gpus(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    nv = FakeNvml()
    with EnergyMeter("nvml", nvml=nv) as m:
        pass
    assert m.idle_watts == pytest.approx(80.0)


def busy(seconds: float) -> None:
    end = time.process_time() + seconds
    x = 0
    while time.process_time() < end:
        x += 1


def test_estimate_is_cpu_time_times_watts() -> None:
    with EnergyMeter("estimate", cpu_watts_per_core=10.0) as m:
        busy(0.2)
    assert m.source == "estimate"
    assert m.cpu_seconds >= 0.15
    assert m.joules > 0
    assert m.joules == pytest.approx(m.cpu_seconds * 10.0)
    assert "estimate" in m.note
    with EnergyMeter("estimate", cpu_watts_per_core=10.0) as idle:
        time.sleep(0.2)
    assert idle.joules < m.joules / 2  # sleeping costs (almost) no CPU time


def test_auto_fallback_order(sysfs: Path, tmp_path: Path) -> None:
    assert EnergyMeter(nvml=FakeNvml(), rapl_root=sysfs).start().stop().source == "nvml"
    no_driver = FakeNvml(fail_init=True)
    assert EnergyMeter(nvml=no_driver, rapl_root=sysfs).start().stop().source == "rapl"
    no_gpu = FakeNvml(count=0)
    assert EnergyMeter(nvml=no_gpu, rapl_root=sysfs).start().stop().source == "rapl"
    assert no_gpu.inited == 0
    empty = tmp_path / "empty"
    assert EnergyMeter(nvml=no_driver, rapl_root=empty).start().stop().source == "estimate"


def test_auto_without_pynvml_and_torch_without_cuda(
    monkeypatch: pytest.MonkeyPatch, sysfs: Path, tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "pynvml", None)  # not installed: import fails
    assert EnergyMeter(rapl_root=tmp_path / "none").start().stop().source == "estimate"
    monkeypatch.setitem(sys.modules, "pynvml", FakeNvml())
    cpu_torch = types.SimpleNamespace(cuda=types.SimpleNamespace(is_available=lambda: False))
    monkeypatch.setitem(sys.modules, "torch", cpu_torch)
    assert EnergyMeter(rapl_root=sysfs).start().stop().source == "rapl"
    cuda_torch = types.SimpleNamespace(cuda=types.SimpleNamespace(is_available=lambda: True))
    monkeypatch.setitem(sys.modules, "torch", cuda_torch)
    assert EnergyMeter(rapl_root=sysfs).start().stop().source == "nvml"


def test_block_exception_propagates_and_meter_stops() -> None:
    with pytest.raises(RuntimeError, match="boom"), EnergyMeter("estimate") as m:
        raise RuntimeError("boom")
    assert m.seconds > 0


def test_unknown_source() -> None:
    with pytest.raises(ValueError, match="unknown energy source"):
        EnergyMeter("watts")


def test_nvml_idle_is_averaged_before_the_block(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0")
    nv = FakeNvml()
    readings = iter([40_000, 60_000, 50_000, 70_000] + [90_000] * 1000)  # idle mean: 55 W
    nv.nvmlDeviceGetPowerUsage = lambda h: next(readings)
    with EnergyMeter("nvml", nvml=nv, idle_seconds=0.03) as m:
        nv.energy_mj[0] += 300_000
    # one reading at open (40 W), then the idle window's samples; the block's counter is intact
    assert 45.0 <= m.idle_watts <= 65.0 and m.idle_watts != pytest.approx(40.0)
    assert m.gross_joules == pytest.approx(300.0)
    assert m.joules == pytest.approx(300.0 - m.idle_watts * m.seconds)


def test_thread_clock_counts_only_this_thread() -> None:
    import threading

    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            pass

    other = threading.Thread(target=spin)
    other.start()
    try:
        with EnergyMeter("estimate", cpu_clock="thread") as mine:
            time.sleep(0.3)  # this thread idles while the other one burns CPU
    finally:
        stop.set()
        other.join()
    assert mine.cpu_seconds < 0.1
