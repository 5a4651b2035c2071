# kh3server's answers to byte sequences: the reference of hil/test_differential.py.
#
# Written from K-Team's kh3server.c (libkorebot >= 1.18, src/tests/kh3server.c, J. Tharin 2012) as
# docs/protocol.md §5.1 describes it: its readLine, getArgs and command functions, and the canonical
# tty it reads. NOT captured from a robot; replace a row by a robot's bytes when one is recorded.
# What the dsPIC's native firmware answers is UNCONFIRMED: no row describes it.
#
# Each case:
#   send        the host's writes, each sent 0.1 s after the previous (after its answer); YAML escapes
#   icrnl       whether the robot's port translates CR to LF (default true: a freshly opened tty)
#   kh3server   kh3server's answers in order, without their \r\n; {re: ...} a regular expression,
#               {frame: 67} the binary X frame
#   strict      the strict rule set's answers: each is kh3server's or $ (the differential suite checks it)
#   state       what kh3server leaves in the robot: setpoint [left, right] (raw speed units), target
#               [left, right] (pulses), config {index: value}, braitenberg (mode on)
#   strict_state  what strict leaves, where it refused something (else it must equal state)
#   source      the kh3server function whose behaviour the case shows
cases:
  - name: "the manual's form drives backwards"
    send: ["D,l-5000,l-5000\n"]
    kh3server: ["d"]
    strict: ["d"]
    state: {setpoint: [-5000, -5000]}
    source: "SetSpeed"

  - name: "no width prefix: the sign is the character dropped"
    send: ["D,-5000,-5000\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [5000, 5000]}
    strict_state: {setpoint: [0, 0]}
    source: "SetSpeed"

  - name: "no width prefix: 5000 loses its 5"
    send: ["D,l100,l100\n", "D,5000,5000\n"]
    kh3server: ["d", "d"]
    strict: ["d", "$"]
    state: {setpoint: [0, 0]}
    strict_state: {setpoint: [100, 100]}
    source: "SetSpeed"

  - name: "no width prefix on C's value"
    send: ["C,0,31\n"]
    kh3server: ["c"]
    strict: ["$"]
    state: {config: {0: 1}}
    strict_state: {config: {0: 4}}
    source: "configureOS"

  - name: "no width prefix on F's targets"
    send: ["F,l500,l500\n", "F,1000,1000\n"]
    kh3server: ["f", "f"]
    strict: ["f", "$"]
    state: {target: [0, 0]}
    strict_state: {target: [500, 500]}
    source: "SetTargetProfile"

  - name: "decimals are truncated by atol"
    send: ["D,l14761.025,l14761.025\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [14761, 14761]}
    source: "SetSpeed"

  - name: "MATLAB num2str: no prefix and decimals"
    send: ["D,14761.025,14761.025\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [4761, 4761]}
    source: "SetSpeed"

  - name: "spaces stand in for the prefix"
    send: ["D, 100, 100\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [100, 100]}
    source: "SetSpeed"

  - name: "a trailing comma"
    send: ["D,l100,l100,\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [100, 100]}
    source: "getArgs"

  - name: "an exponent stops atol"
    send: ["D,l1e-05,l1e-05\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [1, 1]}
    source: "SetSpeed"

  - name: "empty fields vanish in strtok"
    send: ["D,,l100,,l200\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [100, 200]}
    source: "getArgs"

  - name: "a plus sign"
    send: ["D,l+7,l+7\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [7, 7]}
    source: "SetSpeed"

  - name: "the character after the letter is skipped"
    send: ["Dxl100,l200\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [100, 200]}
    source: "process_command"

  - name: "an argument longer than its 10-byte buffer is cut by the next one"
    send: ["D,l000000001234,l5\n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [1, 5]}
    source: "getArgs"

  - name: "a line over 82 characters: the first 82 are the command"
    send: ["D,l100,l100                                                                                \n"]
    kh3server: ["d"]
    strict: ["$"]
    state: {setpoint: [100, 100]}
    source: "readLine"

  - name: "a bare CR ends the line where CR is translated"
    icrnl: true
    send: ["D,l100,l100\r"]
    kh3server: ["d"]
    strict: ["d"]
    state: {setpoint: [100, 100]}
    source: "readLine, ICRNL"

  - name: "a bare CR ends nothing on a port left raw"
    icrnl: false
    send: ["D,l100,l100\r"]
    kh3server: []
    strict: []
    state: {setpoint: [0, 0]}
    source: "readLine, canonical tty"

  - name: "CR LF works on a port left raw"
    icrnl: false
    send: ["B\r\n"]
    kh3server: ["b,3,0"]
    strict: ["b,3,0"]
    source: "readLine, tcflush"

  - name: "LF works on a port left raw"
    icrnl: false
    send: ["B\n"]
    kh3server: ["b,3,0"]
    strict: ["b,3,0"]
    source: "readLine"

  - name: "a CR before the command is an empty readLine"
    icrnl: false
    send: ["\rB\n"]
    kh3server: ["b,3,0"]
    strict: ["$"]
    source: "readLine"

  - name: "what follows a CR in a raw tty line is flushed"
    icrnl: false
    send: ["B\rE\n"]
    kh3server: ["b,3,0"]
    strict: ["$"]
    source: "readLine, com_send's tcflush"

  - name: "D does not leave the Braitenberg mode"
    send: ["A,0\n", "D,l0,l0\n"]
    kh3server: ["a", "d"]
    strict: ["a", "$"]
    state: {braitenberg: true}
    strict_state: {braitenberg: true}
    source: "braitenberg"

  - name: "A,2 leaves it and stops the motors"
    send: ["A,0\n", "A,2\n"]
    kh3server: ["a", "a"]
    strict: ["a", "a"]
    state: {braitenberg: false, setpoint: [0, 0]}
    source: "braitenberg"

  - name: "A,0 inside the mode nests: one A,2 leaves one level"
    send: ["A,0\n", "A,0\n", "A,2\n"]
    kh3server: ["a", "a", "a"]
    strict: ["a", "$", "a"]
    state: {braitenberg: true}
    strict_state: {braitenberg: false}
    source: "braitenberg (recursive process_command)"

  - name: "A,2 outside the mode changes nothing"
    send: ["D,l1000,l1000\n", "A,2\n"]
    kh3server: ["d", "a"]
    strict: ["d", "a"]
    state: {setpoint: [1000, 1000], braitenberg: false}
    source: "braitenberg"

  - name: "A,1 runs the IR loop too"
    send: ["A,1\n"]
    kh3server: ["a"]
    strict: ["a"]
    state: {braitenberg: true}
    source: "braitenberg"

  - name: "A reads its mode with atoi: l2 is 0"
    send: ["A,l2\n"]
    kh3server: ["a"]
    strict: ["$"]
    state: {braitenberg: true}
    strict_state: {braitenberg: false}
    source: "braitenberg"

  - name: "A with a bad mode"
    send: ["A,3\n"]
    kh3server: ["$"]
    strict: ["$"]
    state: {braitenberg: false}
    source: "braitenberg"

  - name: "V,3 is printed %3.3u"
    send: ["V,3\n"]
    kh3server: ["v,1400"]
    strict: ["v,1400"]
    source: "batStatus"

  - name: "V with a bad selector or argument count"
    send: ["V,9\n", "V,1,2\n"]
    kh3server: ["$", "$"]
    strict: ["$", "$"]
    source: "batStatus"

  - name: "X is kh3server's binary frame"
    send: ["X\n"]
    kh3server: [{frame: 67}]
    strict: ["$"]
    source: "BinaryRead"

  - name: "unknown and lower-case letters"
    send: ["Q\n", "S\n", "T\n", "U\n", "W\n", "Y\n", "d\n", "\u0000B\n"]
    kh3server: ["$", "$", "$", "$", "$", "$", "$", "$"]
    strict: ["$", "$", "$", "$", "$", "$", "$", "$"]
    source: "process_command"

  - name: "arguments a command does not read"
    send: ["B,1\n", "E,5\n"]
    kh3server: ["b,3,0", "e,0,0"]
    strict: ["$", "$"]
    source: "revisionOS, GetSpeed"

  - name: "N"
    send: ["N\n"]
    kh3server: [{re: "n(,\\d+){12}"}]
    strict: [{re: "n(,\\d+){12}"}]
    source: "ReadProxSensors"

  - name: "G"
    send: ["G,3\n"]
    kh3server: [{re: "g(,\\d+){17}"}]
    strict: [{re: "g(,\\d+){17}"}]
    source: "GetUS"

  - name: "C with its prefix"
    send: ["C,0,d3\n"]
    kh3server: ["c"]
    strict: ["c"]
    state: {config: {0: 3}}
    source: "configureOS"

  - name: "H, I, R, K, Z, M"
    send: ["H,d1,d200,d5,d10\n", "I,l5,l-5\n", "R\n", "K,1,1\n", "Z\n", "M\n"]
    kh3server: ["h", "i", "r,5,-5", "k", "z", "m"]
    strict: ["h", "i", "r,5,-5", "k", "z", "m"]
    source: "ConfigPID, SetEncPosition, ReadPos, SetLED, tstampRST, InitMot"
