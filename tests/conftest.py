"""Shared test setup: the project root and tests/ (for _util) on sys.path, and one torch thread."""

import os
import sys

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)
torch.set_num_threads(1)
