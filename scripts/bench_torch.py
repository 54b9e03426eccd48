"""The reference for `handful bench estimator`: the paper's pad autoencoder
and naive classifier trained in PyTorch on CPU with the same data, batch,
optimiser, dropout and oversampling as handful's candle code.

Usage: python3 bench_torch.py DATA.safetensors EPOCHS THREADS
Prints one JSON object: seconds per epoch of each part.
"""

import json
import sys
import time

import torch
from safetensors.torch import load_file


class PadAutoencoder(torch.nn.Module):
    # Conv(12) -> Conv(6) -> 2x2 max-pool -> FC(6) -> FC(36) -> 2x upsample
    # -> ConvTranspose(6) -> ConvTranspose(12) -> ConvTranspose(1), 3x3,
    # stride 1, padding 1, ReLU between, dropout 0.5 on the code path.
    def __init__(self):
        super().__init__()
        self.conv1 = torch.nn.Conv2d(1, 12, 3, padding=1)
        self.conv2 = torch.nn.Conv2d(12, 6, 3, padding=1)
        self.code = torch.nn.Linear(36, 6)
        self.expand = torch.nn.Linear(6, 36)
        self.up1 = torch.nn.ConvTranspose2d(6, 6, 3, padding=1)
        self.up2 = torch.nn.ConvTranspose2d(6, 12, 3, padding=1)
        self.up3 = torch.nn.ConvTranspose2d(12, 1, 3, padding=1)
        self.drop = torch.nn.Dropout(0.5)

    def forward(self, x):
        b = x.shape[0]
        h = x.reshape(b, 1, 4, 6)
        h = torch.relu(self.conv1(h))
        h = torch.relu(self.conv2(h))
        h = torch.nn.functional.max_pool2d(h, 2).reshape(b, 36)
        code = self.code(self.drop(h))
        h = torch.relu(self.expand(code)).reshape(b, 6, 2, 3)
        h = torch.nn.functional.interpolate(h, size=(4, 6), mode="nearest")
        h = torch.relu(self.up1(h))
        h = torch.relu(self.up2(h))
        return self.up3(h).reshape(b, 24)


def mlp(inputs, outputs):
    layers, dims = [], [inputs, 256, 128, 64]
    for a, b in zip(dims, dims[1:]):
        layers += [torch.nn.Linear(a, b), torch.nn.ReLU(), torch.nn.Dropout(0.5)]
    layers.append(torch.nn.Linear(64, outputs))
    return torch.nn.Sequential(*layers)


def main():
    path, epochs, threads = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    torch.set_num_threads(threads)
    torch.manual_seed(1)
    data = load_file(path)
    palm, raw, labels = data["palm"], data["raw"], data["labels"].long()
    batch = 500

    ae = PadAutoencoder()
    opt = torch.optim.Adam(ae.parameters(), lr=1e-3)
    start = time.perf_counter()
    for _ in range(epochs):
        for i in range(0, palm.shape[0], batch):
            x = palm[i : i + batch]
            loss = torch.nn.functional.mse_loss(ae(x), x)
            opt.zero_grad()
            loss.backward()
            opt.step()
    ae_s = (time.perf_counter() - start) / epochs

    net = mlp(raw.shape[1], 5)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    counts = torch.bincount(labels, minlength=5).float()
    weights = 1.0 / counts[labels]
    start = time.perf_counter()
    for _ in range(epochs):
        # Oversampling by class weight: each epoch draws n samples.
        order = torch.multinomial(weights, raw.shape[0], replacement=True)
        for i in range(0, raw.shape[0], batch):
            idx = order[i : i + batch]
            loss = torch.nn.functional.cross_entropy(net(raw[idx]), labels[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    mlp_s = (time.perf_counter() - start) / epochs

    print(
        json.dumps(
            {
                "torch": torch.__version__,
                "threads": threads,
                "autoencoder_s_per_epoch": ae_s,
                "classifier_s_per_epoch": mlp_s,
            }
        )
    )


if __name__ == "__main__":
    main()
