"""CAN protocol: the DBC (single source of truth), codec with E2E checks, bus from config."""
