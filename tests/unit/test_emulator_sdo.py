"""The emulator's nodes commissioned by a stock CANopen master (the ``canopen`` package) over a python-can
virtual bus: identity, mode of operation, TPDO mapping, heartbeat time, SDO abort codes.

The emulator runs its lockstep loop in a thread (it answers SDO between SYNCs; the plant advances only
when the master sends SYNC); every wait of the master has a generous timeout and nothing asserts timing.
"""

import itertools
import threading

import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from hil_gateway.can.buses import CanBuses
from hil_gateway.can.cia402 import Cia402State, ModeOfOperation, state_from_statusword
from hil_gateway.can.config import config_from_dict
from hil_gateway.can.eds import CYLINDER_EDS, CYLINDER_IDENTITY, DRIVE_EDS, DRIVE_IDENTITY, eds_dir
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.scenario import load_scenario
from plant_emulator.config import EmulatorConfig
from plant_emulator.emulator import Emulator
from plant_emulator.profile import load_plant_profile

PARAMS = load_robot_params()
_channels = itertools.count()
TIMEOUT_S = 5.0
DRIVE_NODE, CYL_NODE = 1, 0x11


@pytest.fixture
def plant():
    """(emulator, canopen network, drive RemoteNode, cylinder RemoteNode); one virtual wire for both buses."""
    channel = f"emu_sdo_{next(_channels)}"
    cfg = config_from_dict(
        {
            "buses": {
                "drive": {"interface": "virtual", "channel": channel},
                "leg": {"interface": "virtual", "channel": channel},
            }
        }
    )
    buses = CanBuses(cfg)
    emu = Emulator(
        cfg,
        PARAMS,
        load_scenario("test4"),
        buses,
        EmulatorConfig(clock="lockstep", start="rest"),
        plant=load_plant_profile("ideal"),
    )
    stop = threading.Event()
    thread = threading.Thread(target=emu.run, kwargs={"should_stop": stop.is_set}, daemon=True)
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    drive = network.add_node(DRIVE_NODE, str(eds_dir() / DRIVE_EDS))
    cyl = network.add_node(CYL_NODE, str(eds_dir() / CYLINDER_EDS))
    for node in (drive, cyl):
        node.sdo.RESPONSE_TIMEOUT = TIMEOUT_S
    thread.start()
    yield emu, network, drive, cyl
    stop.set()
    thread.join(timeout=10)
    network.disconnect()
    buses.shutdown()


def test_identity_and_device_name(plant):
    emu, _net, drive, cyl = plant
    for node, ident, name in (
        (drive, DRIVE_IDENTITY, "wheel drive"),
        (cyl, CYLINDER_IDENTITY, "leg cylinder"),
    ):
        assert node.sdo[0x1000].raw & 0xFFFF == 402
        identity = node.sdo[0x1018]
        assert identity[0].raw == 4
        assert identity[1].raw == ident.vendor_id
        assert identity[2].raw == ident.product_code
        assert identity[3].raw == ident.revision
        assert identity[4].raw == node.id  # the emulator's serial number is the node id
        assert node.sdo[0x1008].raw == f"BITNAZA {name}"  # segmented upload (19 / 20 characters)
        assert node.sdo[0x1017].raw == round(emu.cfg.drives.heartbeat_period_s * 1e3)
    assert emu.stats["sdo_rx"] > 0


def test_mode_of_operation_write_changes_the_node(plant):
    emu, _net, drive, cyl = plant
    assert drive.sdo[0x6060].raw == ModeOfOperation.CYCLIC_SYNC_TORQUE == drive.sdo[0x6061].raw
    assert cyl.sdo[0x6061].raw == ModeOfOperation.CYCLIC_SYNC_POSITION
    drive.sdo[0x6060].raw = ModeOfOperation.CYCLIC_SYNC_VELOCITY
    assert drive.sdo[0x6061].raw == ModeOfOperation.CYCLIC_SYNC_VELOCITY
    assert emu.drives[0].mode_of_operation == ModeOfOperation.CYCLIC_SYNC_VELOCITY
    assert emu.drives[1].mode_of_operation == ModeOfOperation.CYCLIC_SYNC_TORQUE  # only node 1 changed
    with pytest.raises(SdoAbortedError) as err:  # profile torque: not in 0x6502
        drive.sdo[0x6060].raw = ModeOfOperation.PROFILE_TORQUE
    assert err.value.code == 0x06090030
    assert drive.sdo[0x6061].raw == ModeOfOperation.CYCLIC_SYNC_VELOCITY
    drive.sdo[0x6060].raw = ModeOfOperation.CYCLIC_SYNC_TORQUE
    assert emu.drives[0].mode_of_operation == ModeOfOperation.CYCLIC_SYNC_TORQUE


def test_abort_codes(plant):
    _emu, _net, drive, _cyl = plant
    cases = [
        (lambda: drive.sdo.upload(0x2000, 0), 0x06020000),  # object does not exist
        (lambda: drive.sdo.upload(0x1018, 9), 0x06090011),  # sub-index does not exist
        (lambda: drive.sdo.download(0x1018, 1, b"\x01\x00\x00\x00"), 0x06010002),  # read only
        (lambda: drive.sdo.download(0x6060, 0, b"\x08\x00"), 0x06070010),  # 2 bytes for an INTEGER8
        (lambda: drive.sdo.download(0x6071, 0, (5000).to_bytes(2, "little")), 0x06090030),  # > HighLimit
    ]
    for call, code in cases:
        with pytest.raises(SdoAbortedError) as err:
            call()
        assert err.value.code == code, hex(err.value.code)
    assert drive.sdo[0x6041].raw & 0x4F == 0x40  # the server is still fine: switch on disabled


def _sync_until(network, pdo_map):
    """Send SYNCs until ``pdo_map`` received a TPDO (each SYNC advances the lockstep plant one period)."""
    for _ in range(20):
        network.sync.transmit()
        if pdo_map.wait_for_reception(timeout=TIMEOUT_S / 10) is not None:
            return
    raise AssertionError(f"no {pdo_map.name} after 20 SYNCs")


def test_tpdo_mapping_read_and_changed(plant):
    emu, network, drive, _cyl = plant
    drive.tpdo.read()
    tpdo1 = drive.tpdo[1]
    assert tpdo1.cob_id == 0x181 and tpdo1.enabled and tpdo1.trans_type == 1
    assert [(v.index, v.length) for v in tpdo1.map] == [(0x6041, 16), (0x6077, 16)]
    assert [(v.index, v.length) for v in drive.tpdo[2].map] == [(0x606C, 32), (0x6064, 32)]
    drive.rpdo.read()
    assert [(v.index, v.length) for v in drive.rpdo[1].map] == [(0x6040, 16), (0x6071, 16)]

    # remap TPDO1 to statusword + position actual (pre-operational: the node waits for NMT start)
    tpdo1.clear()
    tpdo1.add_variable(0x6041)
    tpdo1.add_variable(0x6064)
    tpdo1.save()
    assert drive.sdo[0x1A00][0].raw == 2
    assert drive.sdo[0x1A00][2].raw == 0x60640020
    assert drive.sdo[0x1800][1].raw == 0x181  # re-enabled by save()
    assert emu.canopen[DRIVE_NODE].passthrough_cobs() == ()  # TPDO1 is packed anew, TPDO2 behind it too

    drive.nmt.state = "OPERATIONAL"
    _sync_until(network, tpdo1)
    assert len(tpdo1.data) == 6
    assert state_from_statusword(tpdo1["Statusword"].raw) is Cia402State.SWITCH_ON_DISABLED
    _sync_until(network, drive.tpdo[2])
    assert tpdo1["Position actual value"].raw == drive.tpdo[2]["Position actual value"].raw
    assert drive.sdo[0x6064].raw == tpdo1["Position actual value"].raw

    # operational: the mapping is locked (CiA 301 procedure needs PRE-OPERATIONAL)
    drive.sdo[0x1800][1].raw = 0x181 | 0x8000_0000
    with pytest.raises(SdoAbortedError) as err:
        drive.sdo[0x1A00][0].raw = 0
    assert err.value.code == 0x08000022
    drive.sdo[0x1800][1].raw = 0x181

    # an NMT reset restores the EDS mapping
    drive.nmt.state = "RESET"
    drive.nmt.wait_for_bootup(TIMEOUT_S)
    assert drive.sdo[0x1A00][2].raw == 0x60770010
    assert emu.canopen[DRIVE_NODE].passthrough_cobs() == (0x181, 0x281)  # both as the codec builds them
    assert emu.stats["sdo_rx"] > 0


def test_mapping_rules(plant):
    _emu, _net, drive, _cyl = plant
    m = drive.sdo[0x1A00]
    with pytest.raises(SdoAbortedError) as err:  # PDO still valid
        m[0].raw = 0
    assert err.value.code == 0x08000022
    drive.sdo[0x1800][1].raw = 0x181 | 0x8000_0000
    m[0].raw = 0
    for entry, code in (
        (0x20000020, 0x06020000),  # no such object
        (0x10180120, 0x06040041),  # not mappable
        (0x60410020, 0x06040041),  # wrong length
    ):
        with pytest.raises(SdoAbortedError) as err:
            m[1].raw = entry
        assert err.value.code == code, hex(entry)
    for s in range(1, 4):
        m[s].raw = 0x606C0020
    with pytest.raises(SdoAbortedError) as err:  # 96 bits
        m[0].raw = 3
    assert err.value.code == 0x06040042
    m[0].raw = 2
    with pytest.raises(SdoAbortedError) as err:  # entries only while sub 0 = 0
        m[1].raw = 0x60410010
    assert err.value.code == 0x08000022


def test_heartbeat_time_write(plant):
    emu, network, drive, _cyl = plant
    drive.sdo[0x1017].raw = 0  # node 1 stops its heartbeat
    seen = []
    network.subscribe(0x701, lambda cob, data, ts: seen.append(data))
    network.subscribe(0x702, lambda cob, data, ts: seen.append(b"other"))
    for _ in range(15):  # 15 periods of 20 ms: several 100 ms heartbeats of node 2
        network.sync.transmit()
        assert drive.sdo[0x1017].raw == 0  # a round trip: the emulator handled the SYNC before answering
    assert b"other" in seen
    assert all(d == b"other" for d in seen)
    assert emu.stats["tx:heartbeat"] > 0
