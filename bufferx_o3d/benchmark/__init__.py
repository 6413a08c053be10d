"""The generalization benchmark: methods behind one interface, metrics, a resumable runner and reports."""
