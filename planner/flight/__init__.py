"""The flight loop (``loop``), its decision log (``decision_log``), replay (``replay``) and the
flight-loop benchmark (``bench``)."""
