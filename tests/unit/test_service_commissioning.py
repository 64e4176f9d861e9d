"""Start-up commissioning by SDO (hil_gateway.service.commissioning) against the emulator's nodes: identity,
PDO mapping, heartbeat time, mode of operation; a mismatch refuses the start with a clear error."""

import itertools

import pytest

from hil_gateway.can.buses import CanBuses
from hil_gateway.can.cia402 import ModeOfOperation
from hil_gateway.can.config import config_from_dict
from hil_gateway.can.eds import DRIVE_EDS, DRIVE_IDENTITY, eds_dir
from hil_gateway.cli import main
from hil_gateway.model.params import load_robot_params
from hil_gateway.resources import data_path
from hil_gateway.service.commissioning import CommissioningConfig, CommissioningError, commission
from hil_gateway.service.config import service_config_from_dict
from hil_gateway.world.scenario import load_scenario
from plant_emulator.config import EmulatorConfig
from plant_emulator.emulator import Emulator
from plant_emulator.profile import load_plant_profile

PARAMS = load_robot_params()
_channels = itertools.count()


@pytest.fixture
def plant():
    """(can config, emulator (lockstep, pumped), the gateway side's buses, pump)."""
    k = next(_channels)
    cfg = config_from_dict(
        {
            "buses": {
                "drive": {"interface": "virtual", "channel": f"comm_drive_{k}"},
                "leg": {"interface": "virtual", "channel": f"comm_leg_{k}"},
            }
        }
    )
    emu_buses, gw_buses = CanBuses(cfg), CanBuses(cfg)
    emu = Emulator(
        cfg,
        PARAMS,
        load_scenario("test4"),
        emu_buses,
        EmulatorConfig(clock="lockstep", start="rest"),
        plant=load_plant_profile("ideal"),
    )
    yield cfg, emu, gw_buses, lambda: emu.poll(0.0)
    emu_buses.shutdown()
    gw_buses.shutdown()


def test_commissioning_reads_identity_and_sets_the_mode(plant):
    cfg, emu, buses, pump = plant
    other = []
    conf = CommissioningConfig(
        enabled=True, drive_mode=ModeOfOperation.CYCLIC_SYNC_VELOCITY, sdo_timeout_s=5.0
    )
    reports = commission(cfg, conf, buses, pump, lambda bus, msg: other.append(msg.arbitration_id))
    assert [r.node_id for r in reports] == [
        *cfg.drives.nodes,
        *(n for leg in cfg.cylinders.nodes for n in leg),
    ]
    drive = reports[0]
    assert (drive.vendor_id, drive.product_code, drive.revision) == (
        DRIVE_IDENTITY.vendor_id,
        DRIVE_IDENTITY.product_code,
        DRIVE_IDENTITY.revision,
    )
    assert drive.serial == cfg.drives.nodes[0]
    assert all(r.mode == ModeOfOperation.CYCLIC_SYNC_VELOCITY for r in reports[:4])
    assert all(r.mode == ModeOfOperation.CYCLIC_SYNC_POSITION for r in reports[4:])
    assert [d.mode_of_operation for d in emu.drives] == [ModeOfOperation.CYCLIC_SYNC_VELOCITY] * 4
    assert 0x701 in other  # the boot-ups went to the caller, not lost
    assert "vendor 0x00B17A2A" in drive.line()


def test_pdo_mapping_write_restores_the_dbc_layout(plant):
    cfg, emu, buses, pump = plant
    co = emu.canopen[cfg.drives.nodes[1]]
    co.od.set(0x1A01, 2, 0x60770010)  # a drive whose TPDO2 carries torque instead of position
    with pytest.raises(CommissioningError, match=r"node 2 \(drive W2\): TPDO2 mapping \(0x1A01\)"):
        commission(cfg, CommissioningConfig(enabled=True, sdo_timeout_s=5.0), buses, pump)
    commission(cfg, CommissioningConfig(enabled=True, pdo_mapping="write", sdo_timeout_s=5.0), buses, pump)
    assert co.od.value(0x1A01, 2) == 0x60640020
    assert co.od.value(0x1801, 1) == 0x282


def test_wrong_identity_refuses(plant, tmp_path):
    cfg, _emu, buses, pump = plant
    other_eds = tmp_path / "other_drive.eds"
    text = (eds_dir() / DRIVE_EDS).read_text()
    other_eds.write_text(text.replace("DefaultValue=0x57440001", "DefaultValue=0x12345678"))
    conf = CommissioningConfig(enabled=True, drive_eds=str(other_eds), sdo_timeout_s=5.0)
    with pytest.raises(CommissioningError) as err:
        commission(cfg, conf, buses, pump)
    msg = str(err.value)
    assert "node 1 (drive W1): identity 0x1018 product code is 0x57440001" in msg
    assert "other_drive.eds says 0x12345678" in msg


def test_unsupported_mode_refuses(plant):
    cfg, _emu, buses, pump = plant
    conf = CommissioningConfig(
        enabled=True, cylinder_mode=ModeOfOperation.CYCLIC_SYNC_TORQUE, sdo_timeout_s=5.0
    )
    with pytest.raises(
        CommissioningError, match=r"node 17 \(cylinder L1C1\): a write of 0x0A to 0x6060.*0x06090030"
    ):
        commission(cfg, conf, buses, pump)


def test_the_table_is_read_and_checked():
    s = service_config_from_dict({"commissioning": {"enabled": True, "drive_mode": 9}}, None)
    assert s.commissioning.enabled and s.commissioning.drive_mode == 9
    with pytest.raises(ValueError, match="pdo_mapping"):
        service_config_from_dict({"commissioning": {"pdo_mapping": "sometimes"}}, None)


def test_run_refuses_to_start_without_answers(tmp_path, capsys):
    """`hil-gateway run` with commissioning on and no node on the bus: one clear line, exit status 2."""
    cfg = tmp_path / "gateway.toml"
    text = data_path("gateway.toml").read_text()
    text = text.replace(
        "enabled = false                      # on for a real robot", "enabled = true  # on for a real robot"
    )
    text = text.replace("sdo_timeout_s = 0.5", "sdo_timeout_s = 0.2")
    cfg.write_text(text)
    code = main(
        ["run", "--config", str(cfg), "--no-zenoh", "--bus", "virtual", "--channel", f"x{next(_channels)}"]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert (
        "commissioning failed, not starting: node 1 (drive W1): no SDO answer to a read of 0x1018 sub 1"
        in err
    )
