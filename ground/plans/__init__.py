"""Plan files (QGroundControl .plan/.mission, QGC WPL, our TOML) -> mission items."""
