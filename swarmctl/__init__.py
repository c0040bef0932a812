"""swarmctl: leaderless affine formation swarms over Zenoh and MAVLink."""

__version__ = "0.1.0"
