"""Logs that defend themselves: the stored DBC and configuration carry a digest that the
readers check; a mismatch is one line naming the log, and ``--trust-dbc FILE`` decodes
with another DBC."""

from __future__ import annotations

import contextlib
import dataclasses
import io
from pathlib import Path

import pytest
from mcap.records import Attachment
from mcap.writer import CompressionType
from test_mcap_log import session_frames, write_log

import dbc
from bus.mcaplog.reader import LogFormatError, iter_records, load_log
from bus.mcaplog.recover import _Rewriter
from bus.mcaplog.schema import CONFIG_ATTACHMENT, DBC_ATTACHMENT
from loaderbus import cli

GOLDEN = Path(__file__).parent / "data" / "golden" / "lockstep_2s.mcap"


def _altered(src: Path, dst: Path, name: str, change: bytes, to: bytes) -> None:
    """A copy of ``src`` whose attachment ``name`` has ``change`` replaced by ``to`` (a
    valid MCAP file: the attachment's CRC is written anew, only the digest disagrees)."""
    with open(dst, "wb") as out:
        rewriter = _Rewriter(out, src, 1024 * 1024, CompressionType.ZSTD)
        for rec in iter_records(src):
            if isinstance(rec, Attachment) and rec.name == name:
                assert change in rec.data
                rec = dataclasses.replace(rec, data=bytes(rec.data).replace(change, to, 1))
            rewriter.take(rec)
        assert rewriter.finish()


def _cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(argv)
    return code, err.getvalue()


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A log as today's logger writes it (both digests), with a configuration."""
    path = tmp_path_factory.mktemp("digest") / "log.mcap"
    write_log(path, session_frames(20), config={"workplace": {"receiver": {"passes": 4}}})
    return path


def test_a_changed_byte_in_the_stored_dbc_is_one_line_naming_the_log(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    # one changed byte: a scale of 0.4 becomes 0.5 (decodes silently wrong without a check)
    _altered(GOLDEN, bad, DBC_ATTACHMENT, b"(0.4,0)", b"(0.5,0)")
    with pytest.raises(LogFormatError, match="does not match its digest"):
        load_log(bad)
    for argv in (
        ["view", str(bad), "--rrd", str(tmp_path / "x.rrd")],
        ["replay", "--verify", str(bad)],
    ):
        code, err = _cli(argv)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1, err
        assert str(bad) in lines[0] and "digest" in lines[0] and "--trust-dbc" in lines[0]


def test_trust_dbc_decodes_with_the_file_given(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    _altered(GOLDEN, bad, DBC_ATTACHMENT, b"(0.4,0)", b"(0.5,0)")
    contract = tmp_path / "contract.dbc"
    contract.write_text(dbc.dbc_text())
    decoded, good = load_log(bad, trust_dbc=dbc.dbc_text()), load_log(GOLDEN)
    throttle = decoded.messages["MACHINE_CONTROLS"].signals["ThrottleRequest"]
    assert (
        throttle.tolist() == good.messages["MACHINE_CONTROLS"].signals["ThrottleRequest"].tolist()
    )
    code, err = _cli(["replay", "--verify", str(bad), "--trust-dbc", str(contract)])
    assert code == 0, err


def test_a_changed_configuration_is_refused(written: Path, tmp_path: Path) -> None:
    assert load_log(written).config["workplace"]["receiver"]["passes"] == 4
    bad = tmp_path / "bad.mcap"
    _altered(written, bad, CONFIG_ATTACHMENT, b'"passes"', b'"pusses"')
    with pytest.raises(LogFormatError, match="configuration stored in the log does not match"):
        load_log(bad)


def test_a_log_that_predates_the_digests_still_reads() -> None:
    assert len(load_log(GOLDEN).frames) > 0
