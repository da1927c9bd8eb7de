"""The REST API's routers, one per area: trials, labels, supervision (questions and the e-stop),
arms (teleoperation), exports and reports, the console; ``server.api.auth`` has whoami."""
