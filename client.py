import socket, time, sys
H=('127.0.0.1',18101)
def c(): 
    s=socket.create_connection(H,timeout=3); return s
def rd(s,t=1.0):
    s.settimeout(t); d=b''
    try:
        while True:
            x=s.recv(4096)
            if not x: d+=b'<EOF>'; break
            d+=x
    except socket.timeout: pass
    return d
# 1 garbage
s=c(); s.sendall(bytes(range(256))*4); print('garbage ->', rd(s)[:60]); s.close(); time.sleep(0.5)
# 2 half a packet (SYNC0 = FA FB 03 00 00 00), send half then close
s=c(); s.sendall(b'\xfa\xfb\x03\x00'); print('half ->', rd(s)[:60]); s.close(); time.sleep(0.5)
# 3 proper sync then disconnect mid-packet
s=c(); s.sendall(b'\xfa\xfb\x03\x00\x00\x00'); print('sync0 ->', rd(s)[:60]); s.sendall(b'\xfa\xfb\x03\x01\x00\x01'); print('sync1 ->', rd(s)[:40]); s.sendall(b'\xfa\xfb\x03\x02\x00\x02'); print('sync2 ->', rd(s)[:60]); s.sendall(b'\xfa\xfb\x09\x0b'); s.close(); time.sleep(0.5)
# 4 bad checksum, huge length byte
s=c(); s.sendall(b'\xfa\xfb\xff'+b'\x00'*300); s.sendall(b'\xfa\xfb\x03\x00\x00\xff'); print('badck ->', rd(s)[:60]); s.close(); time.sleep(0.5)
# 4b length 0/1/2
s=c(); s.sendall(b'\xfa\xfb\x00\xfa\xfb\x01\x00\xfa\xfb\x02\x00\x00'); print('len012 ->', rd(s)[:60]); s.close(); time.sleep(0.5)
# 5 two clients at once
a=c(); a.sendall(b'\xfa\xfb\x03\x00\x00\x00'); time.sleep(0.2)
b=c(); print('second ->', rd(b,1.5)[:60]); print('first still ->', rd(a,0.5)[:40]); a.close(); b.close(); time.sleep(0.5)
# 6 open session, OPEN, receive SIPs, RST disconnect
import struct
s=c()
for p in [b'\xfa\xfb\x03\x00\x00\x00',b'\xfa\xfb\x03\x01\x00\x01',b'\xfa\xfb\x03\x02\x00\x02',b'\xfa\xfb\x03\x01\x00\x01']:
    s.sendall(p); time.sleep(0.3)
d=rd(s,1.5); print('after open bytes', len(d))
s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack('ii',1,0)); s.close(); time.sleep(0.5)
# 7 many rapid connects
for i in range(30):
    x=c(); x.sendall(b'\xfa'); x.close()
time.sleep(0.5)
s=c(); s.sendall(b'\xfa\xfb\x03\x00\x00\x00'); print('final sync0 ->', rd(s)[:60]); s.close()
