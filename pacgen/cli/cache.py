"""``pacgen cache info|clear [--cache DIR]``: what the build cache holds, and emptying it."""

from __future__ import annotations

from pacgen.cli.commands import help_of


def cmd_cache(args) -> int:
    from pacgen.backends import cache

    folder = cache.check_dir(args.cache) if args.cache else cache.default_dir()
    if folder is None:
        print(f"no build cache: ${cache.ENV} is 'off' (give --cache DIR)")
        return 0
    if args.action == "clear":
        n, size = cache.clear(folder)
        print(f"removed {n} build(s), {size / 1024 ** 2:.1f} MiB, from {folder}")
        return 0
    found = cache.entries(folder)
    total = sum(size for _, size, _ in found)
    print(f"{folder}: {len(found)} build(s), {total / 1024 ** 2:.1f} MiB of at most "
          f"{cache.LIMIT_BYTES / 1024 ** 3:.0f} GiB (the builds used longest ago go first)")
    return 0


def register(sub) -> None:
    from pacgen.backends import cache

    p = sub.add_parser("cache", help=help_of("cache"))
    p.add_argument("action", choices=["info", "clear"], help="info: folder, builds and size; clear: remove every build")
    p.add_argument("--cache", metavar="DIR",
                   help=f"the cache folder (default ${cache.ENV}, else {cache.default_dir_text()})")
    p.set_defaults(func=cmd_cache)
