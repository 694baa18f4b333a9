"""rad2cli.models.linear: oneDNN inference gives F.linear's answers; autograd keeps F.linear."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from rad2cli.models import linear
from rad2cli.models.linear import MLP, Linear, active_backend, linear_backend

needs_onednn = pytest.mark.skipif(linear._OP is None, reason="this torch has no oneDNN linear op")


def hand_layer() -> Linear:
    layer = Linear(2, 3)
    with torch.no_grad():
        layer.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
        layer.bias.copy_(torch.tensor([0.5, 0.0, -1.0]))
    return layer


@pytest.fixture
def op_calls(monkeypatch):
    """Record every call of the oneDNN op (and still compute it)."""
    calls = []
    real = linear._OP

    def recording(x, w, b, attr, scalars, algorithm):
        calls.append(attr)
        return real(x, w, b, attr, scalars, algorithm)

    monkeypatch.setattr(linear, "_OP", recording)
    return calls


@needs_onednn
def test_linear_hand_computed_on_both_backends(op_calls):
    x = torch.tensor([[1.0, 2.0], [-1.0, 0.5]])
    want = torch.tensor([[1.5, 2.0, 2.0], [-0.5, 0.5, -1.5]])
    layer = hand_layer()
    with torch.inference_mode():
        assert torch.equal(layer(x), want)
        assert op_calls == ["none"]
        with linear_backend("aten"):
            assert active_backend() == "aten"
            assert torch.equal(layer(x), want)
    assert op_calls == ["none"]  # aten: F.linear only
    assert active_backend() == "onednn"


@needs_onednn
def test_linear_matches_f_linear_on_decision_shapes():
    torch.manual_seed(0)
    layer = Linear(128, 256)
    x = torch.randn(4, 32, 9, 128)  # (B, M, Tp + 1, d)
    with torch.no_grad():
        got, want = layer(x), F.linear(x, layer.weight, layer.bias)
    assert got.shape == (4, 32, 9, 256)
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-5)
    with torch.no_grad():  # non-contiguous input, no bias
        xt = torch.randn(4, 128, 9).transpose(1, 2)
        torch.testing.assert_close(Linear(128, 8, bias=False)(xt).shape, torch.Size([4, 9, 8]))


@needs_onednn
@pytest.mark.parametrize("bias", [True, False])
def test_autograd_on_onednn_gives_f_linear_gradients(op_calls, bias):
    torch.manual_seed(0)
    layer, ref = Linear(5, 3, bias=bias), nn.Linear(5, 3, bias=bias)
    ref.load_state_dict(layer.state_dict())
    x = torch.randn(2, 7, 5, requires_grad=True)
    x_ref = x.detach().clone().requires_grad_()
    layer(x).square().sum().backward()
    ref(x_ref).square().sum().backward()
    assert op_calls == ["none"] * 3  # forward, dx, dW
    for got, want in ((x.grad, x_ref.grad), (layer.weight.grad, ref.weight.grad)):
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)
    if bias:
        torch.testing.assert_close(layer.bias.grad, ref.bias.grad, rtol=1e-6, atol=1e-6)


@needs_onednn
def test_frozen_weights_give_only_the_input_gradient(op_calls):
    layer = hand_layer().requires_grad_(False)
    x = torch.tensor([[1.0, 2.0]], requires_grad=True)
    layer(x).sum().backward()  # d/dx Σ (Wx + b) = column sums of W
    assert torch.equal(x.grad, torch.tensor([[2.0, 2.0]]))
    assert op_calls == ["none", "none"]  # forward and dx; no dW
    assert layer.weight.grad is None


def test_aten_backend_trains_with_f_linear(op_calls):
    layer = hand_layer()
    with linear_backend("aten"):
        layer(torch.ones(1, 2)).sum().backward()
    assert op_calls == []
    assert torch.equal(layer.weight.grad, torch.ones(3, 2))


@needs_onednn
def test_mlp_fuses_gelu_and_keeps_state_dict_keys(op_calls):
    torch.manual_seed(0)
    m = MLP(6, 16, 4)
    ref = nn.Sequential(nn.Linear(6, 16), nn.GELU(), nn.Dropout(0.0), nn.Linear(16, 4))
    assert list(m.state_dict()) == list(ref.state_dict()) == ["0.weight", "0.bias", "3.weight", "3.bias"]
    ref.load_state_dict(m.state_dict())
    x = torch.randn(3, 10, 6)
    with torch.inference_mode():
        torch.testing.assert_close(m(x), ref(x), rtol=1e-6, atol=1e-6)
    assert op_calls == ["gelu", "none"]
    with torch.enable_grad():  # autograd: GELU apart, the two products on oneDNN
        x.requires_grad_()
        m(x).sum().backward()
    assert op_calls == ["gelu", "none", "none", "none", "none", "none", "none", "none"]


@needs_onednn
def test_mlp_with_dropout_in_training_mode_drops(op_calls):
    m = MLP(8, 64, 8, dropout=0.5).train()
    x = torch.ones(2, 8)
    with torch.no_grad():
        a, b = m(x), m(x)
    assert not torch.equal(a, b)  # dropout is sampled, so the fused path was not taken
    assert "gelu" not in op_calls
    m.eval()
    with torch.no_grad():
        assert torch.equal(m(x), m(x))


def test_bad_backend_name():
    with pytest.raises(ValueError, match="linear backend 'mkl' must be one of onednn, aten"):
        with linear_backend("mkl"):
            pass


def test_a_bad_rad2_linear_is_one_line_naming_it(monkeypatch):
    import importlib

    from rad2cli.errors import Rad2InputError

    monkeypatch.setenv("RAD2_LINEAR", "mkl")
    try:
        with pytest.raises(Rad2InputError) as e:
            importlib.reload(linear)
        assert str(e.value) == "RAD2_LINEAR='mkl' must be one of onednn, aten (field RAD2_LINEAR)"
    finally:
        monkeypatch.delenv("RAD2_LINEAR")
        importlib.reload(linear)
    assert active_backend() == ("onednn" if linear._OP is not None else "aten")
