"""MapPreload (trajbench.converters.nuscenes.convert): the forked map loader beside the
table reader. Its results and errors equal the serial load's, and closing it never waits
on the child, whatever the child is doing."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest

from trajbench.converters.nuscenes import convert as convert_module
from trajbench.converters.nuscenes.convert import MapPreload
from trajbench.converters.nuscenes_map import load_location_map
from trajbench.converters.synthetic import SynthConfig, write_dataroot
from trajbench.core.errors import DataError

VERSION = "v1.0-trainval"
RESOLUTION = 2.0


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataroot(
        tmp_path_factory.mktemp("preload") / "root", SynthConfig(scenes=1, seed=11)
    )


def _location(root: Path) -> str:
    logs = json.loads((root / VERSION / "log.json").read_text())
    return str(logs[0]["location"])


def _close_within(preload: MapPreload, seconds: float) -> bool:
    """Whether close() returned within ``seconds`` (run in a thread; a hang stays alive)."""
    closer = threading.Thread(target=preload.close, daemon=True)
    closer.start()
    closer.join(seconds)
    return not closer.is_alive()


def test_take_gives_the_serial_load(dataroot: Path) -> None:
    location = _location(dataroot)
    preload = MapPreload.start(dataroot, VERSION, RESOLUTION)
    try:
        assert preload.started == [location]
        (taken,) = preload.take([location])
    finally:
        preload.close()
    serial = load_location_map(dataroot, location, RESOLUTION)
    assert taken.location == serial.location
    assert len(taken.lanes) == len(serial.lanes) and len(taken.lanes) > 0
    assert [lane.token for lane in taken.lanes] == [lane.token for lane in serial.lanes]


def test_a_broken_map_raises_the_serial_loads_error(dataroot: Path, tmp_path: Path) -> None:
    root = tmp_path / "root"
    (root / "maps" / "expansion").mkdir(parents=True)
    (root / VERSION).mkdir()
    (root / VERSION / "log.json").write_bytes((dataroot / VERSION / "log.json").read_bytes())
    location = _location(dataroot)
    (root / "maps" / "expansion" / f"{location}.json").write_text('{"version": ')
    with pytest.raises(DataError) as serial:
        load_location_map(root, location, RESOLUTION)
    preload = MapPreload.start(root, VERSION, RESOLUTION)
    try:
        with pytest.raises(DataError) as preloaded:
            preload.take([location])
    finally:
        preload.close()
    assert str(preloaded.value) == str(serial.value)


def test_close_kills_a_child_that_is_still_sending(
    dataroot: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a result far larger than a pipe's buffer that nothing takes: close() returns
    # whether the child is still loading, sending or done (a multiprocessing.Pool whose
    # worker is killed while it sends a result leaves its queue's lock held, and the
    # pool's shutdown then waits for ever)
    monkeypatch.setattr(convert_module, "_load_location_map", lambda *args: b"x" * (64 << 20))
    preload = MapPreload.start(dataroot, VERSION, RESOLUTION)
    process = preload.process
    assert process is not None and process.is_alive()
    assert _close_within(preload, 120.0)
    assert preload.process is None and not process.is_alive()


class _TwoPartError(Exception):
    """Pickles, but does not unpickle (its constructor wants two arguments)."""

    def __init__(self, what: str, where: str) -> None:
        super().__init__(f"{what} at {where}")


def _raise_two_part(*args: object) -> None:
    raise _TwoPartError("bad lane", "record 7")


def test_an_error_that_does_not_unpickle_still_reaches_the_caller(
    dataroot: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(convert_module, "_load_location_map", _raise_two_part)
    preload = MapPreload.start(dataroot, VERSION, RESOLUTION)
    raised: list[BaseException] = []

    def take() -> None:
        try:
            preload.take([_location(dataroot)])
        except BaseException as error:  # noqa: BLE001 - what the caller would see
            raised.append(error)

    taker = threading.Thread(target=take, daemon=True)
    taker.start()
    taker.join(120.0)
    try:
        assert not taker.is_alive()  # the receiving thread read the message
        (error,) = raised
        assert isinstance(error, RuntimeError)
        assert "bad lane at record 7" in str(error) and _location(dataroot) in str(error)
    finally:
        preload.close()


def test_a_child_that_dies_is_reported_with_the_dataroot(
    dataroot: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(convert_module, "_load_location_map", lambda *args: os._exit(3))
    preload = MapPreload.start(dataroot, VERSION, RESOLUTION)
    try:
        with pytest.raises(RuntimeError, match=r"ended \(exit code 3\) before the map of"):
            preload.take([_location(dataroot)])
    finally:
        preload.close()
