import asyncio, sys, time
listen, host, port = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
delay, every, stall = float(sys.argv[4]), float(sys.argv[5]), float(sys.argv[6])
t0 = time.monotonic()
def held_until(t):
    k = int((t - t0) // every)
    start = t0 + k * every
    return start + stall if k >= 1 and t < start + stall else t
async def pump(reader, writer):
    q = asyncio.Queue()
    async def out():
        while True:
            due, data = await q.get()
            if not data:
                writer.close()
                return
            wait = held_until(max(due, time.monotonic())) - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
    task = asyncio.create_task(out())
    while True:
        data = await reader.read(65536)
        q.put_nowait((time.monotonic() + delay, data))
        if not data:
            break
    await task
async def handle(cr, cw):
    ur, uw = await asyncio.open_connection(host, port)
    await asyncio.gather(pump(cr, uw), pump(ur, cw))
async def main():
    server = await asyncio.start_server(handle, "127.0.0.1", listen)
    print("slow link up", file=sys.stderr, flush=True)
    async with server:
        await server.serve_forever()
asyncio.run(main())
