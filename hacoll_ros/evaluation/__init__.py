"""The paper's experiment: hacoll evaluate and its figures."""
