"""torchcatch: catching objects in flight (Kim, Shukla, Billard, IEEE T-RO 2014) as PyTorch modules."""

__version__ = "0.1.0"
