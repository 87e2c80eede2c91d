"""``swarm-study devices udev``: a udev rules file for every Taranis id and the LPMS-B2's rfcomm
port, with its install instructions as comments (the output is the file itself)."""

from __future__ import annotations

import re

import pytest

from app.cli import main
from app.commands.devices_udev import RULES_FILE, udev_rules
from devices.transmitter.taranis import TARANIS_IDS

# One udev rule: comma-separated KEY{attr}OP"value" items (udev(7)).
ITEM = re.compile(r'([A-Z]+)(?:\{([A-Za-z_]+)\})?(==|!=|\+=|=|:=)"([^"]*)"')


def _rules(text: str) -> list[dict[str, tuple[str, str]]]:
    out = []
    for line in text.splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        items = line.split(", ")
        rule = {}
        for item in items:
            m = ITEM.fullmatch(item)
            assert m, f"not a udev item: {item!r} in {line!r}"
            key = m.group(1) + (f"{{{m.group(2)}}}" if m.group(2) else "")
            assert key not in rule, line
            rule[key] = (m.group(3), m.group(4))
        out.append(rule)
    return out


def test_the_command_prints_the_rules(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["devices", "udev"]) == 0
    out = capsys.readouterr().out
    assert out == udev_rules() and out.endswith("\n")
    assert f"swarm-study devices udev | sudo tee {RULES_FILE}" in out
    assert "udevadm control --reload-rules" in out and "usermod -aG plugdev,dialout" in out


def test_every_taranis_id_gets_its_usb_and_hidraw_node() -> None:
    rules = _rules(udev_rules())
    access = {"MODE": ("=", "0660"), "GROUP": ("=", "plugdev"), "TAG": ("+=", "uaccess")}
    for vid, pid in TARANIS_IDS:
        v, p = f"{vid:04x}", f"{pid:04x}"
        usb = [r for r in rules if r.get("SUBSYSTEM") == ("==", "usb")
               and r.get("ATTR{idVendor}") == ("==", v) and r.get("ATTR{idProduct}") == ("==", p)]  # fmt: skip
        # hidraw nodes are children of the USB device: matched with ATTRS (any parent).
        hidraw = [r for r in rules if r.get("SUBSYSTEM") == ("==", "hidraw")
                  and r.get("KERNEL") == ("==", "hidraw*")
                  and r.get("ATTRS{idVendor}") == ("==", v)
                  and r.get("ATTRS{idProduct}") == ("==", p)]  # fmt: skip
        assert len(usb) == 1 and len(hidraw) == 1, (v, p)
        for r in (usb[0], hidraw[0]):
            assert {k: r[k] for k in access} == access
    assert len(rules) == 2 * len(TARANIS_IDS) + 1


def test_the_lpms_rfcomm_port_is_for_dialout() -> None:
    (rfcomm,) = [r for r in _rules(udev_rules()) if "rfcomm" in r.get("KERNEL", ("", ""))[1]]
    assert rfcomm == {
        "KERNEL": ("==", "rfcomm[0-9]*"),
        "SUBSYSTEM": ("==", "tty"),
        "MODE": ("=", "0660"),
        "GROUP": ("=", "dialout"),
    }


def test_the_file_sorts_before_the_rule_that_applies_uaccess() -> None:
    name = RULES_FILE.rsplit("/", 1)[1]
    assert name.endswith(".rules") and name < "73-seat-late.rules"
