"""The transport tables of each layer agree: every boards.transport name has its part in each table that concerns it."""
from controller.backends import BACKENDS, backend_class
from hal.backend import Backend
from hal.board_set import BoardSetBackend
from hal.transports import WIRE_TRANSPORTS, capture_transport, raw_traffic_suffix
from rig.cfg_hal import TRANSPORT_NAMES, BoardsSection


def test_the_config_accepts_exactly_the_names_the_composition_root_builds():
    assert set(BACKENDS) == set(TRANSPORT_NAMES)
    for name in TRANSPORT_NAMES:
        assert BoardsSection(transport=name).transport == name
        assert issubclass(backend_class(name), Backend)


def test_every_wire_transport_has_a_backend_an_emulator_and_a_raw_capture():
    assert set(WIRE_TRANSPORTS) <= set(TRANSPORT_NAMES)
    for name, wire in WIRE_TRANSPORTS.items():
        assert wire.emulator.startswith("sim_backend.") and callable(wire.emulator_factory())
        assert backend_class(name) is wire.backend_class() and issubclass(wire.backend_class(), BoardSetBackend)
        assert raw_traffic_suffix(name) == wire.raw_suffix and wire.raw_suffix in wire.capture_suffixes
        assert capture_transport(f"run{wire.raw_suffix}") is wire


def test_raw_captures_name_their_transport_unambiguously():
    suffixes = [s for wire in WIRE_TRANSPORTS.values() for s in wire.capture_suffixes]
    assert len(suffixes) == len(set(suffixes))
    assert {raw_traffic_suffix(name) for name in set(TRANSPORT_NAMES) - set(WIRE_TRANSPORTS)} == {None}
