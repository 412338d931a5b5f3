"""The same residual MLP, loss and batch as the Rust regularize benchmark, in PyTorch on the
CPU, for a side-by-side figure. Usage: regularize_torch.py INPUT WIDTH BLOCKS BATCH.
Exits with an error line when torch is not installed (the Rust benchmark then skips it)."""
import sys
import time

try:
    import torch
except ImportError:
    sys.exit("torch is not installed")

inputs, width, blocks, batch = (int(v) for v in sys.argv[1:5])
dim = 512
torch.manual_seed(0)


class Mlp(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.input = torch.nn.Linear(inputs, width)
        self.blocks = torch.nn.ModuleList(
            torch.nn.ModuleList([torch.nn.Linear(width, width), torch.nn.Linear(width, width)]) for _ in range(blocks))
        self.output = torch.nn.Linear(width, dim)

    def forward(self, x):
        h = torch.relu(self.input(x))
        for a, b in self.blocks:
            h = torch.relu(h + b(torch.relu(a(h))))
        return self.output(h)


model = Mlp()
optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.0)
x = torch.rand(batch, inputs) * 2 - 1
y = torch.rand(batch, dim) * 0.1 - 0.05
p = torch.full((batch,), 0.8)


def step():
    optimizer.zero_grad()
    f = model(x)
    loss = (p * (((f - y) ** 2).sum(-1) + 1.0 * (1 - torch.nn.functional.cosine_similarity(f, y, dim=-1, eps=1e-8)))).mean()
    loss.backward()
    optimizer.step()


for threads in (1, 2):
    torch.set_num_threads(threads)
    step()
    steps = max(6, 32768 // batch)
    rates = []
    for _ in range(3):  # the median of three timings: this machine's neighbours come and go
        started = time.perf_counter()
        for _ in range(steps):
            step()
        rates.append(steps * batch / (time.perf_counter() - started))
    rate = sorted(rates)[1]
    print(f"pytorch {torch.__version__} threads {threads}: {rate:.0f} samples/s")
