-- p2os.lua -- Wireshark dissector for Pioneer P2OS/AROS frames inside serial capture records.
--
-- Frame (both directions; devices.md 2.2, 2.3):
--
--   +0 FA FB   sync
--   +2 N       bytes that follow, checksum included (type + data + 2)
--   +3 type    command number (client -> robot) or packet type (robot -> client)
--   +4 ...     data, multi-byte values little-endian
--   +N+1 chk   checksum, HIGH byte first: sum of big-endian byte pairs from +3 over
--              the N-2 bytes, mod 65536; an odd last byte is XORed into the low byte
--
-- Use (serial records of LINKTYPE_RTAC_SERIAL, or UPPER_PDU records naming "p2os"):
--   tshark -X lua_script:tools/p2os.lua -d rtacser.data,p2os -r capture.pcapng -V
-- Direction: outbound records (frame.p2p_dir 0, the bridge is the client) hold
-- commands, inbound ones server packets (SIP 0x32/0x33, ENCODER 0x90, SYNC echoes).
-- With no direction a type of 0x20 or more is taken as a server packet.
-- A record may hold several frames; garbage between frames and a frame cut at
-- the record's end are shown, not hidden.

local p2os = Proto("p2os", "Pioneer P2OS")

local command_names = {
    [0] = "SYNC0/PULSE", [1] = "SYNC1/OPEN", [2] = "SYNC2/CLOSE", [3] = "POLLING", [4] = "ENABLE",
    [5] = "SETA", [6] = "SETV", [7] = "SETO", [8] = "MOVE", [9] = "ROTATE", [10] = "SETRV",
    [11] = "VEL", [12] = "HEAD", [13] = "DHEAD", [15] = "SAY", [17] = "JOYINFO", [18] = "CONFIG",
    [19] = "ENCODER", [21] = "RVEL", [22] = "DCHEAD", [23] = "SETRA", [28] = "SONAR", [29] = "STOP",
    [30] = "DIGOUT", [32] = "VEL2", [33] = "GRIPPER", [35] = "ADSEL", [36] = "GRIPPERVAL",
    [37] = "GRIPREQUEST", [40] = "IOREQUEST", [41] = "PTUPOS", [42] = "TTY2", [43] = "GETAUX",
    [44] = "BUMPSTALL", [45] = "TCM2", [46] = "DOCK", [47] = "JOYDRIVE", [50] = "HOSTBAUD",
    [51] = "AUX1BAUD", [52] = "AUX2BAUD", [55] = "E_STOP", [56] = "E_STALL", [58] = "GYRO",
    [65] = "CALCOMP", [82] = "ROTKP", [83] = "ROTKV", [84] = "ROTKI", [85] = "TRANSKP",
    [86] = "TRANSKV", [87] = "TRANSKI",
}
local server_names = {
    [0] = "SYNC0 reply", [1] = "SYNC1 reply", [2] = "SYNC2 reply", [0x20] = "CONFIGpac",
    [0x30] = "SIP", [0x31] = "SIP", [0x32] = "SIP (stopped)", [0x33] = "SIP (moving)", [0x34] = "SIP",
    [0x90] = "ENCODERpac", [0x98] = "GYROpac", [0xE0] = "GRIPPERpac", [0xF0] = "IOpac",
}
local argtype_names = { [0x3B] = "positive integer", [0x1B] = "negative integer", [0x2B] = "string" }

local f = p2os.fields
f.sync = ProtoField.uint16("p2os.sync", "Sync", base.HEX)
f.len = ProtoField.uint8("p2os.len", "Length (N)", base.DEC)
f.cmd = ProtoField.uint8("p2os.cmd", "Command", base.DEC, command_names)
f.type = ProtoField.uint8("p2os.type", "Packet type", base.HEX, server_names)
f.argtype = ProtoField.uint8("p2os.argtype", "Argument type", base.HEX, argtype_names)
f.arg = ProtoField.int32("p2os.arg", "Argument", base.DEC)
f.str = ProtoField.string("p2os.str", "String argument")
f.data = ProtoField.bytes("p2os.data", "Data")
f.checksum = ProtoField.uint16("p2os.checksum", "Checksum", base.HEX)
f.checksum_calc = ProtoField.uint16("p2os.checksum.calculated", "Calculated checksum", base.HEX)
f.checksum_bad = ProtoField.bool("p2os.checksum.bad", "Bad checksum")
f.garbage = ProtoField.bytes("p2os.garbage", "Bytes outside a frame")
f.fragment = ProtoField.bytes("p2os.fragment", "Incomplete frame")
f.xpos = ProtoField.uint16("p2os.sip.xpos", "XPOS", base.DEC)
f.ypos = ProtoField.uint16("p2os.sip.ypos", "YPOS", base.DEC)
f.thpos = ProtoField.int16("p2os.sip.thpos", "THPOS", base.DEC)
f.lvel = ProtoField.int16("p2os.sip.lvel", "L VEL", base.DEC)
f.rvel = ProtoField.int16("p2os.sip.rvel", "R VEL", base.DEC)
f.battery = ProtoField.uint8("p2os.sip.battery", "Battery (0.1 V)", base.DEC)
f.stall = ProtoField.uint16("p2os.sip.stall", "Stall and bumpers", base.HEX)
f.control = ProtoField.int16("p2os.sip.control", "CONTROL", base.DEC)
f.flags = ProtoField.uint16("p2os.sip.flags", "FLAGS", base.HEX)
f.compass = ProtoField.uint8("p2os.sip.compass", "Compass (2 deg)", base.DEC)
f.sonar_count = ProtoField.uint8("p2os.sip.sonar_count", "Sonar count", base.DEC)
f.sonar_disc = ProtoField.uint8("p2os.sip.sonar.disc", "Sonar disc", base.DEC)
f.sonar_range = ProtoField.uint16("p2os.sip.sonar.range", "Sonar range", base.DEC)
f.grip_state = ProtoField.uint8("p2os.sip.grip_state", "GRIP_STATE", base.HEX)
f.anport = ProtoField.uint8("p2os.sip.anport", "ANPORT", base.DEC)
f.analog = ProtoField.uint8("p2os.sip.analog", "ANALOG", base.DEC)
f.digin = ProtoField.uint8("p2os.sip.digin", "DIGIN", base.HEX)
f.digout = ProtoField.uint8("p2os.sip.digout", "DIGOUT", base.HEX)
f.sip_tail = ProtoField.bytes("p2os.sip.tail", "Optional SIP tail")
f.enc_left = ProtoField.int32("p2os.enc.left", "Left encoder", base.DEC)
f.enc_right = ProtoField.int32("p2os.enc.right", "Right encoder", base.DEC)
f.sync_name = ProtoField.stringz("p2os.sync2.name", "Robot name")
f.sync_class = ProtoField.stringz("p2os.sync2.class", "Robot class")
f.sync_subclass = ProtoField.stringz("p2os.sync2.subclass", "Robot subclass")

local ef_bad_checksum = ProtoExpert.new("p2os.checksum.bad.expert", "Bad P2OS checksum",
                                        expert.group.CHECKSUM, expert.severity.ERROR)
local ef_garbage = ProtoExpert.new("p2os.garbage.expert", "Bytes outside a P2OS frame",
                                   expert.group.MALFORMED, expert.severity.WARN)
p2os.experts = { ef_bad_checksum, ef_garbage }

-- XOR of two bytes with arithmetic only (no dependence on bit32/bit being present).
local function xor8(a, b)
    local r, p = 0, 1
    for _ = 1, 8 do
        local x, y = a % 2, b % 2
        if x ~= y then r = r + p end
        a, b, p = (a - x) / 2, (b - y) / 2, p * 2
    end
    return r
end

local function checksum(tvb, first, count)
    local c, i = 0, 0
    while i + 1 < count do
        c = (c + tvb(first + i, 1):uint() * 256 + tvb(first + i + 1, 1):uint()) % 65536
        i = i + 2
    end
    if i < count then
        local lo = c % 256
        c = c - lo + xor8(lo, tvb(first + i, 1):uint())
    end
    return c
end

local function dissect_command(tvb, tree, dstart, dlen, cmd)
    local name = command_names[cmd] or ("CMD " .. cmd)
    if dlen <= 0 then return name end
    local at = tvb(dstart, 1):uint()
    tree:add(f.argtype, tvb(dstart, 1))
    if (at == 0x3B or at == 0x1B) and dlen >= 3 then
        local mag = tvb(dstart + 1, 2):le_uint()
        local value = at == 0x1B and -mag or mag
        tree:add(f.arg, tvb(dstart + 1, 2), value)
        return name .. " " .. value
    elseif at == 0x2B and dlen >= 2 then
        local n = tvb(dstart + 1, 1):uint()
        if n > dlen - 2 then n = dlen - 2 end
        if n > 0 then
            tree:add(f.str, tvb(dstart + 2, n))
            return name .. " \"" .. tvb(dstart + 2, n):string() .. "\""
        end
        return name .. " \"\""
    end
    tree:add(f.data, tvb(dstart, dlen))
    return name
end

local function dissect_sip(tvb, tree, d, dlen)
    local e = d + dlen
    local function have(n) return d + n <= e end
    if not have(17) then tree:add(f.data, tvb(d, dlen)); return "SIP (short)" end
    local x, y, th = tvb(d, 2):le_uint(), tvb(d + 2, 2):le_uint(), tvb(d + 4, 2):le_int()
    tree:add_le(f.xpos, tvb(d, 2)); tree:add_le(f.ypos, tvb(d + 2, 2)); tree:add_le(f.thpos, tvb(d + 4, 2))
    tree:add_le(f.lvel, tvb(d + 6, 2)); tree:add_le(f.rvel, tvb(d + 8, 2)); tree:add(f.battery, tvb(d + 10, 1))
    tree:add_le(f.stall, tvb(d + 11, 2)); tree:add_le(f.control, tvb(d + 13, 2)); tree:add_le(f.flags, tvb(d + 15, 2))
    d = d + 17
    if d + 2 > e then return string.format("SIP x=%d y=%d th=%d", x, y, th) end
    tree:add(f.compass, tvb(d, 1))
    local n = tvb(d + 1, 1):uint()
    tree:add(f.sonar_count, tvb(d + 1, 1))
    d = d + 2
    for _ = 1, n do
        if d + 3 > e then break end
        local st = tree:add(f.sonar_disc, tvb(d, 1))
        st:add_le(f.sonar_range, tvb(d + 1, 2))
        d = d + 3
    end
    local tail = { f.grip_state, f.anport, f.analog, f.digin, f.digout }
    for _, field in ipairs(tail) do
        if d >= e then break end
        tree:add(field, tvb(d, 1)); d = d + 1
    end
    if d < e then tree:add(f.sip_tail, tvb(d, e - d)) end
    return string.format("SIP x=%d y=%d th=%d sonar=%d", x, y, th, n)
end

local function dissect_server(tvb, tree, d, dlen, ptype)
    if ptype >= 0x30 and ptype <= 0x3F then return dissect_sip(tvb, tree, d, dlen) end
    if ptype == 0x90 and dlen >= 8 then
        local l, r = tvb(d, 4):le_int(), tvb(d + 4, 4):le_int()
        tree:add_le(f.enc_left, tvb(d, 4)); tree:add_le(f.enc_right, tvb(d + 4, 4))
        return string.format("ENCODER L=%d R=%d", l, r)
    end
    if ptype == 2 and dlen > 0 then
        local pos, fields = d, { f.sync_name, f.sync_class, f.sync_subclass }
        for _, field in ipairs(fields) do
            if pos >= d + dlen then break end
            local len = 0
            while pos + len < d + dlen and tvb(pos + len, 1):uint() ~= 0 do len = len + 1 end
            local stop = math.min(len + 1, d + dlen - pos)
            tree:add(field, tvb(pos, stop))
            pos = pos + len + 1
        end
        return "SYNC2 reply"
    end
    if dlen > 0 then tree:add(f.data, tvb(d, dlen)) end
    return server_names[ptype] or string.format("type 0x%02x", ptype)
end

function p2os.dissector(tvb, pinfo, root)
    local total = tvb:len()
    if total == 0 then return 0 end
    pinfo.cols.protocol = "P2OS"
    local summaries = {}
    local pos = 0
    local is_cmd_dir = nil
    if pinfo.p2p_dir == 0 then is_cmd_dir = true elseif pinfo.p2p_dir == 1 then is_cmd_dir = false end
    while pos < total do
        -- hunt for FA FB
        local start = pos
        while pos + 1 < total and not (tvb(pos, 1):uint() == 0xFA and tvb(pos + 1, 1):uint() == 0xFB) do
            pos = pos + 1
        end
        if pos + 1 >= total then pos = total end
        if pos > start then
            local g = root:add(f.garbage, tvb(start, pos - start))
            g:add_proto_expert_info(ef_garbage)
        end
        if pos >= total then break end
        if pos + 3 > total then
            root:add(f.fragment, tvb(pos, total - pos)); table.insert(summaries, "[incomplete]"); break
        end
        local n = tvb(pos + 2, 1):uint()
        if n < 3 or pos + 3 + n > total then
            root:add(f.fragment, tvb(pos, total - pos)); table.insert(summaries, "[incomplete]"); break
        end
        local ftree = root:add(p2os, tvb(pos, n + 3))
        ftree:add(f.sync, tvb(pos, 2))
        ftree:add(f.len, tvb(pos + 2, 1))
        local ptype = tvb(pos + 3, 1):uint()
        local cmd = is_cmd_dir
        if cmd == nil then cmd = ptype < 0x20 and ptype > 2 end
        local dstart, dlen = pos + 4, n - 3
        local summary
        if cmd then
            ftree:add(f.cmd, tvb(pos + 3, 1))
            summary = dissect_command(tvb, ftree, dstart, dlen, ptype)
        else
            ftree:add(f.type, tvb(pos + 3, 1))
            summary = dissect_server(tvb, ftree, dstart, dlen, ptype)
        end
        local got = tvb(pos + 3 + n - 2, 2):uint()
        local want = checksum(tvb, pos + 3, n - 2)
        local ct = ftree:add(f.checksum, tvb(pos + 3 + n - 2, 2))
        ftree:add(f.checksum_calc, want):set_generated()
        if got ~= want then
            ftree:add(f.checksum_bad, true):set_generated()
            ct:add_proto_expert_info(ef_bad_checksum)
            summary = summary .. " [BAD CHECKSUM]"
        else
            ftree:add(f.checksum_bad, false):set_generated()
        end
        ftree:append_text(": " .. summary)
        table.insert(summaries, summary)
        pos = pos + 3 + n
    end
    pinfo.cols.info = table.concat(summaries, "; ")
    return total
end

DissectorTable.get("rtacser.data"):add_for_decode_as(p2os)
