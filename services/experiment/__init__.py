"""The paper's experiment (§IV): studies, participants, conditions in a balanced order, and their results."""
