"""Deploying a drone: one TOML file per drone, started the same way on a Jetson and in the emulation.

Public API
----------
config.load_config(path) -> DroneConfig     parse and validate one drone file (ConfigError lists every bad field)
DroneConfig.to_cd_config() / hosting.hosted_together([...])   the runtimes' own configs (CdConfig / SdConfig)
links.ReconnectingTransport, links.open_flight   the MAVLink link a drone file describes (a UART that comes back)
doctor.run_checks(cfg), health.LiveHealth / CdLiveHealth   pre-flight checks; a running SD's / CD's heartbeat health
registration.Registration, joining.cd_registration / sd_registrations   the base station's registry: renewals with health, peers
service.render_unit / install_unit, sdnotify.Watchdog   the systemd unit and its watchdog
``aeroresq companion run --config drone.toml [--config ...]``   start the drone(s)
``aeroresq companion doctor --config drone.toml``               pre-flight health checks
``aeroresq companion install-service --config drone.toml``      a systemd unit that restarts it
"""
