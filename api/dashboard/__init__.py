"""The web dashboard: a static front end (src/, built by `npm run build` into dist/) served at / by serve.py."""
