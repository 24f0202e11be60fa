"""Force-feedback steering wheel (issue 7, paper §II.C): two-port steering model, bilateral controller, passivity."""
