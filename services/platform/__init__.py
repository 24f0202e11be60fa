"""The paper's platform model (Nehaoua et al., eq. 1–22): rail, seat and wheel axes as pure cores."""
