"""Every command refuses an existing output with the same one line, naming --out, the file and
--overwrite."""

from pathlib import Path

import pytest

from torchrecon.cli import main
from torchrecon.cli._args import refuse_existing
from torchrecon.errors import OutputExistsError, TorchreconError


def test_nothing_existing_passes():
    refuse_existing("out", [])


def test_one_and_several_and_an_alternative():
    with pytest.raises(OutputExistsError) as e:
        refuse_existing(Path("runs/a"), ["surface.npz"])
    assert str(e.value) == "--out runs/a: surface.npz exists (pass --overwrite to replace it)"
    assert isinstance(e.value, TorchreconError) and isinstance(e.value, FileExistsError)
    with pytest.raises(OutputExistsError) as e:
        refuse_existing("m.npz", ["m.view0.npz", "m.view1.npz", "m.view2.npz"], "or --resume")
    assert str(e.value) == (
        "--out m.npz: m.view0.npz (and 2 more) exists (pass --overwrite to replace it; or --resume)"
    )


@pytest.mark.parametrize(
    ("argv", "name"),
    [
        (["composite", "m.npz", "checker", "--out", "{out}"], "{out}"),
        (["simulate-tof", "--random", "0", "--out", "{out}"], "view1.npz"),
    ],
)
def test_commands_print_the_one_line(tmp_path, capsys, argv, name):
    """The check runs before any input is read: an existing output is refused as one line with
    exit status 2, and the file is left as it was."""
    out = tmp_path / "o.png" if argv[0] == "composite" else tmp_path / "run"
    if argv[0] == "composite":
        out.write_bytes(b"keep")
    else:
        out.mkdir()
        (out / "view1.npz").write_bytes(b"keep")
    args = [a.replace("{out}", str(out)) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    want = f"--out {out}: {name.replace('{out}', str(out))} exists (pass --overwrite"
    assert err.count("\n") == 0 and want in err
    kept = out if argv[0] == "composite" else out / "view1.npz"
    assert kept.read_bytes() == b"keep"
