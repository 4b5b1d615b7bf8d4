"""What a worker that plays or trains a learner starts with, beside `worker_start`: torch, with the parts a
learner's first build imports (torch._dynamo, through the optimisers: about a second), and the training harness.

Imported in the fork server, which never computes with torch, so no thread pool is started there.
"""

import torch._dynamo  # noqa: F401 - what torch.optim imports on first use

from . import training  # noqa: F401
