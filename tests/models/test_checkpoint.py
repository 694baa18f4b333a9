import dataclasses
import json
import pickle

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from rad2cli.errors import Rad2InputError
from rad2cli.models.checkpoint import (
    checkpoint_extra,
    load_discriminator,
    load_generator,
    load_model,
    save_checkpoint,
)
from rad2cli.models.discriminator import Discriminator
from rad2cli.models.generator import Generator


@pytest.fixture
def gen(tiny):
    torch.manual_seed(0)
    g = Generator(*tiny)
    with torch.no_grad():  # non-trivial weights everywhere
        for p in g.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return g.eval()


def test_generator_round_trip_bit_exact(tmp_path, gen, make_obs):
    path = save_checkpoint(gen, tmp_path / "g.safetensors", extra={"step": 7})
    loaded = load_generator(path)
    assert loaded.cfg == gen.cfg and loaded.bev_cfg == gen.bev_cfg and loaded.obs_cfg == gen.obs_cfg
    obs = make_obs(2)
    with torch.inference_mode():
        a = gen.sample(obs, 4, generator=torch.Generator().manual_seed(0))
        b = loaded.sample(obs, 4, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)
    assert checkpoint_extra(path) == {"step": 7}
    assert isinstance(load_model(path), Generator)
    assert not list(tmp_path.glob("*.tmp"))


def test_discriminator_round_trip_bit_exact(tmp_path, tiny, make_obs):
    torch.manual_seed(1)
    d = Discriminator(*tiny).eval()
    path = save_checkpoint(d, tmp_path / "d.safetensors")
    loaded = load_discriminator(path)
    obs, traj = make_obs(2), torch.randn(2, 5, d.num_waypoints, 2)
    with torch.inference_mode():
        assert torch.equal(d(obs, traj), loaded(obs, traj))


def test_wrong_architecture_refused(tmp_path, gen):
    path = save_checkpoint(gen, tmp_path / "g.safetensors")
    with pytest.raises(Rad2InputError, match="architecture") as err:
        load_discriminator(path)
    assert err.value.file == str(path)


def test_truncated_and_corrupt_files_refused(tmp_path, gen):
    path = save_checkpoint(gen, tmp_path / "g.safetensors")
    data = path.read_bytes()
    trunc = tmp_path / "trunc.safetensors"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(Rad2InputError, match="corrupt or truncated") as err:
        load_generator(trunc)
    assert err.value.file == str(trunc)
    flipped = tmp_path / "flip.safetensors"
    buf = bytearray(data)
    buf[-5] ^= 0xFF  # inside the last tensor's bytes; the header still parses
    flipped.write_bytes(bytes(buf))
    with pytest.raises(Rad2InputError, match="hash"):
        load_generator(flipped)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(Rad2InputError):
        load_generator(garbage)
    with pytest.raises(Rad2InputError, match="does not exist"):
        load_generator(tmp_path / "missing.safetensors")


def _rewrite(src, dst, meta_update=None, drop=None, replace=None):
    with safe_open(str(src), framework="pt") as f:
        meta = dict(f.metadata())
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    meta.update(meta_update or {})
    if drop:
        tensors.pop(drop)
    if replace:
        tensors.update(replace)
    meta.pop("rad2.sha256")  # forged files without a hash still go through the shape checks
    save_file(tensors, str(dst), metadata=meta)
    return dst


def test_mismatched_config_refused(tmp_path, gen, tiny):
    path = save_checkpoint(gen, tmp_path / "g.safetensors")
    cfgs = json.loads(safe_open(str(path), framework="pt").metadata()["rad2.configs"])
    cfgs["model"]["d_model"] = 64  # config no longer matches the stored tensors
    bad = _rewrite(path, tmp_path / "bad.safetensors", {"rad2.configs": json.dumps(cfgs)})
    with pytest.raises(Rad2InputError, match="does not match") as err:
        load_generator(bad)
    assert err.value.field is not None

    missing = _rewrite(path, tmp_path / "missing.safetensors", drop="out.bias")
    with pytest.raises(Rad2InputError, match="missing tensor") as err:
        load_generator(missing)
    assert err.value.field == "out.bias"

    extra = _rewrite(path, tmp_path / "extra.safetensors", replace={"bogus.weight": torch.zeros(2)})
    with pytest.raises(Rad2InputError, match="unexpected tensor"):
        load_generator(extra)

    cfgs = json.loads(safe_open(str(path), framework="pt").metadata()["rad2.configs"])
    cfgs["model"]["not_a_field"] = 1
    unknown = _rewrite(path, tmp_path / "unknown.safetensors", {"rad2.configs": json.dumps(cfgs)})
    with pytest.raises(Rad2InputError, match="does not match") as err:
        load_generator(unknown)
    assert err.value.field == "model.not_a_field"

    other = dataclasses.replace(tiny[0], dit_layers=3)
    with pytest.raises(Rad2InputError, match="expected config") as err:
        load_generator(path, expect=other)
    assert err.value.field == "model.dit_layers"


class _Evil:
    def __reduce__(self):
        return (exec, ("raise SystemExit('pickle executed')",))


def test_pickle_files_refused(tmp_path, gen):
    p1 = tmp_path / "torch.pt"
    torch.save(gen.state_dict(), p1)
    p2 = tmp_path / "evil.safetensors"
    p2.write_bytes(pickle.dumps(_Evil()))
    for p in (p1, p2):
        with pytest.raises(Rad2InputError, match="pickle"):
            load_generator(p)


def test_a_safetensors_header_length_ending_in_0x80_is_not_taken_for_a_pickle(tmp_path, gen):
    """The header length is the file's first 8 bytes (little-endian): one in 256 valid
    checkpoints starts with byte 0x80, a pickle's protocol byte (found by an RL run)."""
    path = tmp_path / "g.safetensors"
    for pad in range(300):
        save_checkpoint(gen, path, {"pad": "x" * pad})
        if path.read_bytes()[0] == 0x80:
            break
    else:
        pytest.fail("no padding gave a header length ending in 0x80")
    assert load_generator(path).state_dict().keys() == gen.state_dict().keys()
