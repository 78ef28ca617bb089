"""A slow store for the object-storage figures (docs/results.md, "Object storage"): a TCP proxy
on 127.0.0.1:LISTEN to 127.0.0.1:TARGET that delays every chunk (up to 64 KiB) the client sends
by DELAY seconds.

    python3 tests/python/slow_proxy.py LISTEN TARGET DELAY
"""
import asyncio, sys
listen, target, delay = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
async def pipe(r, w, d):
    try:
        while True:
            b = await r.read(65536)
            if not b:
                break
            if d:
                await asyncio.sleep(d)
            w.write(b)
            await w.drain()
    except Exception:
        pass
    finally:
        w.close()
async def handle(cr, cw):
    sr, sw = await asyncio.open_connection("127.0.0.1", target)
    await asyncio.gather(pipe(cr, sw, delay), pipe(sr, cw, 0))
async def main():
    s = await asyncio.start_server(handle, "127.0.0.1", listen)
    async with s:
        await s.serve_forever()
asyncio.run(main())
