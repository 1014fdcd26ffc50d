"""The companion's MAVLink layer: signing set-up, asyncio link, vehicle proxy.

Import the submodules directly (this package imports nothing eagerly)::

    from companion.adapters.mavlink.link import open_link
    from companion.adapters.mavlink.vehicle import VehicleConfig, open_vehicle
    from rotorlink.dialect import MODE_DIAG_HOVER, MODE_POSHOLD, MAV_CMD_USER_1, mavlink

    async with open_link(cfg.connect, source_system=1, signing_key=key) as link:
        async with open_vehicle(link, VehicleConfig()) as vehicle:
            await vehicle.wait_detected(timeout_s=30)
            with vehicle.subscribe() as reports:
                async for report in reports:
                    ...

The protocol itself (dialect, constants, stack tables, the signing key format and
clock) is :mod:`rotorlink`, shared with the emulator.

``companion.adapters.mavlink.signing``
    ``load_signing_key(path) -> bytes`` (32 raw bytes, or a passphrase -> SHA-256 as
    MAVProxy), ``key_from_passphrase(text) -> bytes`` (both :mod:`rotorlink.signing`'s,
    raising :class:`~companion.errors.SigningError`), ``signing_timestamp(unix_s)``,
    ``enable_signing(codec, key)`` (SigningError on a key that is not 32 bytes).
``companion.adapters.mavlink.link``
    ``parse_connect_url(url) -> ConnectUrl`` (ConfigError on a bad URL);
    ``DEFAULT_CONNECT = "udpin:0.0.0.0:14540"``.
    ``open_link(url=DEFAULT_CONNECT, *, source_system, source_component=191,
    signing_key=None, queue_size=4096)`` -> async context manager yielding a ``Link``
    (LinkError if it cannot be opened). ``Link``:
    ``codec`` (build messages: ``link.codec.heartbeat_encode(...)``),
    ``source_system`` (settable), ``source_component``, ``signed``, ``closed``,
    ``send_nowait(msg) -> bool``, ``await send(msg) -> bool``,
    ``await recv()`` (LinkError once closed), ``recv_nowait() -> msg | None``,
    ``async for msg in link``, ``stats: LinkStats`` (received, bad, unknown,
    rejected, dropped, sent, send_failed, bytes_received, bytes_sent), ``close()``,
    ``await wait_closed()``, ``set_receiver(callback | None)`` (synchronous delivery
    instead of the queue; the vehicle proxy uses it), ``feed(data, *, datagram=False)``
    (what transports call; tests may inject bytes with it).
    ``UdpLink.local_address`` / ``.peer``; ``TcpLink.connected`` / ``.reconnects``.
``companion.adapters.mavlink.fastpath``
    ``FrameDecoder().decode(datagram) -> msg | None``: one whole unsigned MAVLink 2
    frame straight into the same pymavlink message object (the links use it first
    for datagrams and fall back to pymavlink's parser).
``companion.adapters.mavlink.memory``
    ``memory_link_pair(*, a_system=1, a_component=1, b_system=1, b_component=191,
    signing_key=None, b_signing_key=None, queue_size=4096) -> (MemoryLink, MemoryLink)``:
    in-memory ends with the ``Link`` interface (real frames, no sockets);
    ``MemoryLink.cut()`` / ``.restore()`` silently lose everything (a lost radio).
``companion.adapters.mavlink.vehicle``
    ``VehicleConfig(target_system=None, rotor_count=4, fast_rate_hz=200.0,
    slow_rate_hz=20.0, esc_info_rate_hz=5.0, heartbeat_period_s=1.0,
    vehicle_timeout_s=3.0, stream_silence_s=1.0, stream_retry_max_s=30.0,
    command_timeout_s=1.0, command_retries=3, subscriber_queue=4096,
    request_streams=True)`` (ConfigError when invalid).
    ``open_vehicle(link, config=None, *, clock=time.monotonic)`` -> async context
    manager yielding a ``Vehicle`` (or ``Vehicle(link, config)`` and
    ``await vehicle.run()`` in your own TaskGroup). ``Vehicle``:

    - state: ``system_id``, ``autopilot``, ``heartbeat`` (latest HeartbeatReport),
      ``detected``, ``connected``, ``last_heartbeat_s``, ``reboots``,
      ``await wait_detected(timeout_s=None) -> int`` (VehicleError on timeout),
      ``latest(ReportType)``, ``stream_age_s(msg_id)``,
      ``vehicle_time_estimate(received_s=None)``, ``uptime_s()``;
    - reports: ``subscribe(*, kinds=None, maxsize=None) -> Subscription`` (``async for``,
      ``await get()``, ``get_nowait()``, ``await drain(min_interval_s=0.0) -> list``
      (everything queued, at most one wake-up per interval: the cheap way to consume
      500 msg/s), ``close()``, ``with``, ``dropped``; bounded, drops the oldest
      telemetry, keeps CommandAckReport / StatusTextReport / CommandRequest),
      ``add_listener(callback) -> unsubscribe`` (synchronous, on the receive path);
      items are :mod:`companion.telemetry` reports plus ``CommandRequest(received_s,
      command, params[7], source_system, source_component, confirmation)`` for a
      COMMAND_LONG to component 191 (e.g. MAV_CMD_USER_1 from a ground station);
    - commands (async): ``command_long(command, *params, target_component=1,
      retries=None, timeout_s=None) -> int`` (MAV_RESULT; VehicleError on no ACK or a
      closed link; commands with the same id are serialised, so cancel a superseded
      ``set_mode`` task rather than leaving it retrying),
      ``set_mode(custom_mode) -> int``, ``set_message_interval(msg_id, rate_hz) -> int``,
      ``request_message(msg_id) -> int``;
    - senders (synchronous, never block, never raise on a closed link; return whether
      the link took the frame):
      ``send_offsets(offsets) -> bool`` (SET_ACTUATOR_CONTROL_TARGET group_mlx 3),
      ``send_statustext(severity, text) -> int`` (frames; chunked over 50 chars),
      ``send_named_float(name, value) -> bool``,
      ``send_command_ack(command, result, *, target_system, target_component,
      progress=0, result_param2=0) -> bool``, ``send_heartbeat() -> bool``.
"""
