"""vlmvac: VLM-Vac (ICRA 2025) as a workflow tool, a robot vacuum's perception that learns on the job."""

__version__ = "0.1.0"
