# Nightly retraining of the SPF2 pipeline as a Prefect deployment on a process work pool.
# Step by step in README.md ("Scheduled retraining with Prefect"); in short, from the repository root:
#   prefect server start                                  # one terminal
#   export PREFECT_API_URL=http://127.0.0.1:4200/api      # every other terminal
#   prefect work-pool create spf2 --type process
#   prefect deploy --all
#   prefect worker start --pool spf2
# With no pull section, `prefect deploy` records this checkout as the folder the worker runs the flow in,
# so the relative store and report paths below are inside it.
name: spf2
prefect-version: 3.9.8

deployments:
  - name: spf2-retrain-tiny
    description: Ingest new drives, retrain SPFNet, re-fine-tune the detector on its forecasts, promote the pipeline (alias production-tiny) by the rule over held-out CD and SPF2 AADE.
    entrypoint: flows/prefect_flows.py:retrain
    parameters:
      preset: tiny
      store: data
      out_dir: reports
      add_drives: 1   # simulated data: one new drive a night; real drives: raw_dir: FOLDER and add_drives: 0
    work_pool:
      name: spf2
    concurrency_limit: 1
    schedules:
      - cron: "0 3 * * *"
        timezone: UTC
