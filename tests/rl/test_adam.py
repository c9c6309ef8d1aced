"""kaoffline.rl.adam against torch's own fused Adam."""

import pytest
import torch


def test_reference_adam_equals_torchs_fused_adam_with_the_reference_eps(tmp_path):
    """Bit for bit torch.optim.Adam(fused=True) stepped with eps = reference_eps(step), and each
    reads the other's state_dict through a checkpoint (run directories of either version resume
    in the other)."""
    from kaoffline.rl.adam import ReferenceAdam, reference_eps
    from kaoffline.rl.checkpoint import load_state, save_state

    def through_disk(state_dict):
        save_state(tmp_path, {"opt": state_dict})
        return load_state(tmp_path)["opt"]

    torch.manual_seed(0)
    nets = [torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.ReLU(), torch.nn.Linear(7, 1)) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    torch_opt = torch.optim.Adam(nets[0].parameters(), lr=1e-3, fused=True)
    ours = ReferenceAdam(nets[1].parameters(), lr=1e-3)

    def steps(n, first):
        for step in range(first, first + n):
            grads = [torch.randn_like(p) for p in nets[0].parameters()]
            for net in nets:
                for p, g in zip(net.parameters(), grads):
                    p.grad = g.clone()
            torch_opt.param_groups[0]["eps"] = reference_eps(1e-8, 0.999, step)
            torch_opt.step()
            ours.step()

    def same():
        assert all(torch.equal(p, q) for p, q in zip(nets[0].parameters(), nets[1].parameters()))
        a, b = torch_opt.state_dict(), ours.state_dict()
        assert sorted(a["state"]) == sorted(b["state"]) == [0, 1, 2, 3]
        for i in a["state"]:
            assert all(torch.equal(a["state"][i][k], b["state"][i][k]) for k in ("step", "exp_avg", "exp_avg_sq"))
        assert {k: v for k, v in b["param_groups"][0].items() if k != "eps"} == {
            k: v for k, v in a["param_groups"][0].items() if k != "eps"
        }

    assert ours.state_dict()["state"] == {} == torch_opt.state_dict()["state"]
    steps(5, 1)
    same()
    assert float(ours.state_dict()["state"][0]["step"]) == 5.0
    ours.load_state_dict(through_disk(torch_opt.state_dict()))  # torch's checkpoint into ours, and back
    torch_opt.load_state_dict(through_disk(ours.state_dict()))
    torch_opt.param_groups[0]["eps"] = 1e-8
    steps(3, 6)
    same()
    with pytest.raises(ValueError, match="shape"):
        ReferenceAdam([torch.nn.Parameter(torch.zeros(2))], lr=1e-3).load_state_dict(
            {"state": {0: {"step": torch.tensor(1.0), "exp_avg": torch.zeros(3), "exp_avg_sq": torch.zeros(3)}}}
        )
