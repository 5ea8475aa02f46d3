"""SpaceDex: language-conditioned dexterous grasping in tiered workspaces."""

__version__ = "0.1.0"
