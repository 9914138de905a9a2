"""Studies that run the whole stack to answer one question each (the top layer, beside ``bench/``):
``backend_agreement`` (MJX and native MuJoCo are one simulator) and ``policy_transfer`` (a policy trained on
one backend, evaluated on the other)."""
