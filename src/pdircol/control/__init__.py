"""The whole-body feedback-linearization controller (paper section V), simulator-free."""
