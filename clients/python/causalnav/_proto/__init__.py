"""Generated at build time from proto/causalnav.proto (setup.py); nothing here is committed."""
