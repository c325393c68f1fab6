"""A third-party training task, as a plugin author would write it: a config section ``toy`` and a
task ``toy`` (a small conv net with BatchNorm regressing the mean colour of random images), with no
loop, resume, signal or logging code of its own. Installed through an entry point by
tests/test_task_plugins.py; also imported directly by tests/test_run_loop.py."""
from dataclasses import dataclass, field

from featrecon import hookimpl


@dataclass
class ToyConfig:
    steps: int = 100
    batch_size: int = 4
    lr: float = 0.01
    seed: int = 0
    size: int = 16  # image side
    images: int = 64  # dataset size
    nan_at: list[int] = field(default_factory=list)  # dataset indices whose image is NaN (a bad batch)


@hookimpl
def featrecon_register_config_sections(registry):
    registry.add("toy", ToyConfig, description="the toy task")


def build_task(cfg, dataset=None, own_section: bool = True):
    import torch
    from torch import nn

    from featrecon.training.task import Task

    class Images(torch.utils.data.Dataset):
        def __init__(self, n, size, nan_at=()):
            self.n, self.size, self.nan_at = n, size, set(nan_at or ())

        def __len__(self):
            return self.n

        def __getitem__(self, i):
            x = torch.rand(3, self.size, self.size, generator=torch.Generator().manual_seed(i))
            target = x.mean(0, keepdim=True)
            if i in self.nan_at:
                x = x.clone()
                x[0, 0, 0] = float("nan")
            return {"image": x, "target": target}

    class Fit(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.BatchNorm2d(8), nn.ReLU(), nn.Conv2d(8, 1, 1))

        def forward(self, batch):
            pred = self.net(batch["image"])
            loss = (pred - batch["target"]).abs().mean()
            return loss, {"l1": loss.detach()}, pred

    class ToyTask(Task):
        KIND = "toy"
        COMMAND = "train-task toy"
        RESUME_SECTIONS = ("toy",) if own_section else ()

        def settings(self):
            return self.with_own(self.cfg.toy) if own_section else self.cfg.train

        def build(self, device):
            return Fit().to(device)

        def datasets(self):
            if dataset is not None:
                return dataset
            t = self.cfg.toy
            return Images(t.images, t.size, t.nan_at), Images(8, t.size)

        def validate(self, run, held_out):
            self.module.eval()
            with torch.no_grad():
                losses = [float(self.module({k: v[None] for k, v in held_out[i].items()})[0])
                          for i in range(len(held_out))]
            return {"loss": sum(losses) / len(losses)}

    ToyTask.Images = Images
    return ToyTask(cfg)


@hookimpl
def featrecon_register_tasks(registry):
    registry.add("toy", build_task, description="a toy regression task")
