"""A small kftune client: list trials, start a study, wait for it, load its tables into pandas.

Standard library for HTTP, pandas for the tables. Run as a script against a server:

    python docs/python/kftune_client.py http://127.0.0.1:8080

It starts a tiny study on the server's first trial, waits for it and prints the mean
validation RMSE per filter and calibration. The tests run it against a test server.
"""

import io
import json
import sys
import time
import urllib.request

import pandas as pd


class Kftune:
    """The kftune REST API (docs/api.md); `token` is needed off loopback."""

    def __init__(self, base="http://127.0.0.1:8080", token=None):
        self.base = base.rstrip("/")
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}

    def _request(self, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        headers = dict(self.headers)
        if body is not None:
            headers["Content-Type"] = "application/json"
        request = urllib.request.Request(self.base + path, data=data, headers=headers)
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.read()

    def get(self, path):
        return json.loads(self._request(path))

    def trials(self):
        return self.get("/api/trials")

    def start_study(self, **body):
        """POST /api/studies; `body` as its JSON (trials, filters, calibrations, seed, ...)."""
        return json.loads(self._request("/api/studies", body))["id"]

    def wait(self, study, timeout_s=600.0, poll_s=0.2):
        """Poll until the study is completed, failed or cancelled; return that state."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.get(f"/api/studies/{study}")["state"]
            if state in ("completed", "failed", "cancelled"):
                return state
            time.sleep(poll_s)
        raise TimeoutError(f"study {study} did not finish in {timeout_s} s")

    def table(self, study, part):
        """A result part (results, evaluations, parameters, convergence, statistics) as a DataFrame."""
        return pd.read_csv(io.BytesIO(self._request(f"/api/studies/{study}/{part}?format=csv")))


def main(base):
    client = Kftune(base)
    trial = client.trials()[0]["id"]
    study = client.start_study(
        trials=[trial], filters=["local"], calibrations=["cal1"], population=8, generations=3, seed=1
    )
    state = client.wait(study)
    if state != "completed":
        sys.exit(f"study {study} ended {state}")
    evaluations = client.table(study, "evaluations")
    stored = client.get(f"/api/studies/{study}/evaluations")["evaluations"]
    # The CSV holds the JSON's rows, one per validation.
    assert len(evaluations) == len(stored), (len(evaluations), len(stored))
    assert abs(evaluations["rmse_deg"].sum() - sum(e["rmse_deg"] for e in stored)) < 1e-9
    print(evaluations.groupby(["filter", "calibration"])["rmse_deg"].mean().to_string())
    parameters = client.table(study, "parameters")
    print(f"{len(parameters)} tuned values, {parameters['at_bound'].sum()} on a bound")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "http://127.0.0.1:8080")
