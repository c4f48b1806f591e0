"""Descriptions of each interaction kind, written the way InterHuman's annotators write
("one person ..., the other ..."). `TRAIN` texts are used for training; `HELD_OUT` texts are
paraphrases that no training text uses, for evaluating generalisation to new wording;
`VAL_PARAPHRASES` a second such set, for choosing how new wording is handled.
`{hand}` is replaced by "right" or "left".
"""

TRAIN = {
    "handshake": [
        "two people shake hands with their {hand} hands.",
        "one person reaches out a {hand} hand and the other person shakes it.",
        "the two people greet each other with a handshake.",
        "two persons stand face to face and shake {hand} hands.",
        "one person offers a handshake and the other accepts it firmly.",
        "they walk up to each other and exchange a friendly handshake.",
    ],
    "hug": [
        "two people hug each other.",
        "one person steps forward and embraces the other, who hugs back.",
        "the two people wrap their arms around each other in a warm hug.",
        "two persons approach and give each other a tight hug, then let go.",
        "they hold each other in an embrace for a moment.",
        "one person opens both arms and the other person walks into the hug.",
    ],
    "high_five": [
        "two people give each other a high five with their {hand} hands.",
        "one person raises a {hand} hand and the other slaps it in a high five.",
        "the two people celebrate with a high five.",
        "two persons lift their hands above their heads and clap them together.",
        "they meet each other's raised hand in a quick high five.",
        "one person holds a hand up high and the other gives a high five.",
    ],
    "wave": [
        "two people wave to each other from a distance.",
        "one person waves a {hand} hand at the other, who waves back.",
        "the two people greet each other by waving their hands.",
        "two persons standing apart raise their hands and wave hello.",
        "they say goodbye to each other with a wave.",
        "one person lifts a {hand} arm and waves, and the other person answers with a wave.",
    ],
    "bow": [
        "two people bow to each other.",
        "one person bows to the other, who bows back politely.",
        "the two people bend forward at the waist to greet each other.",
        "two persons face each other and make a respectful bow.",
        "they bow to each other with their arms at their sides.",
        "one person greets the other with a bow and the other returns it.",
    ],
    "push": [
        "one person pushes the other, who staggers backwards.",
        "one person shoves the other with both hands and the other steps back.",
        "a person pushes the other person's chest and the other is pushed away.",
        "one person walks forward and pushes the other, who retreats a few steps.",
        "one person pushes the other person away with both arms.",
        "the first person shoves the second person, who stumbles back.",
    ],
    "punch": [
        "one person punches the other in the abdomen with the {hand} fist.",
        "one person throws a {hand} punch towards the other's stomach and the other doubles over.",
        "a person hits the other person in the belly, who bends forward in pain.",
        "one person raises the fists and punches the other towards the abdomen.",
        "one person jabs the other's stomach and the other steps back.",
        "one person strikes the other in the gut with a {hand} punch.",
    ],
    "kick": [
        "one person kicks the other with the {hand} leg.",
        "one person lifts a {hand} foot and kicks towards the other, who blocks it.",
        "a person kicks at the other person, who steps back to avoid it.",
        "one person performs a front kick towards the other person.",
        "one person kicks the other's leg and the other flinches.",
        "one person raises a knee and kicks forward at the other.",
    ],
    "dance": [
        "two people hold hands and dance together.",
        "the two people dance in a circle while holding each other's hands.",
        "two persons join hands and sway from side to side as they dance.",
        "one person takes the other's hands and they turn around together.",
        "they dance slowly, holding both hands and turning.",
        "two people hold hands and move around each other in a dance.",
    ],
    "approach": [
        "two people walk towards each other and stop face to face.",
        "one person and the other person approach each other and stop.",
        "the two people walk up to each other from far away.",
        "two persons walk forward until they meet in the middle.",
        "they come closer to each other and stand still.",
        "two people walk towards each other and stop in front of each other.",
    ],
    "clap": [
        "two people clap their hands together.",
        "the two people play a clapping game, clapping their own hands and then each other's.",
        "two persons face each other and clap each other's palms.",
        "one person claps with the other person in a rhythm.",
        "they clap their hands and then press their palms against each other's.",
        "two people stand close and clap hands together twice.",
    ],
    "point": [
        "one person points at the other with the {hand} hand.",
        "one person points a finger at the other, who raises both hands.",
        "a person points at the other person, who looks surprised.",
        "one person extends a {hand} arm and points at the other person.",
        "one person accuses the other by pointing at them.",
        "one person points towards the other, and the other lifts the hands in defence.",
    ],
    "circle": [
        "two people circle each other in a fighting stance.",
        "the two people move around each other with their fists raised.",
        "two persons step sideways around each other, ready to fight.",
        "two boxers circle each other with their guards up.",
        "they keep their hands up and walk in a circle facing each other.",
        "two people face each other in a fighting pose and circle around.",
    ],
    "pat_shoulder": [
        "one person pats the other on the shoulder.",
        "one person puts a {hand} hand on the other's shoulder and pats it.",
        "a person taps the other person's shoulder a few times.",
        "one person comforts the other by patting the shoulder.",
        "one person reaches out and pats the other person's shoulder with the {hand} hand.",
        "one person gives the other an encouraging pat on the shoulder.",
    ],
    "hand_over": [
        "one person hands an object to the other.",
        "one person gives something to the other, who takes it with the {hand} hand.",
        "a person passes an item to the other person.",
        "one person holds out an object and the other person receives it.",
        "one person offers something in the {hand} hand and the other takes it.",
        "one person passes the other a small object, and the other brings it close.",
    ],
    "fist_bump": [
        "two people bump their fists together.",
        "one person holds out a {hand} fist and the other bumps it.",
        "the two people greet each other with a fist bump.",
        "two persons touch their fists in front of them.",
        "they give each other a quick fist bump.",
        "one person offers a fist bump and the other returns it.",
    ],
    "celebrate": [
        "two people raise their arms and celebrate together.",
        "the two people cheer with both arms in the air.",
        "two persons celebrate a victory by lifting their hands above their heads.",
        "one person throws both arms up and the other cheers too.",
        "they celebrate together, waving their raised arms.",
        "two people lift their arms high in joy, facing each other.",
    ],
}

HELD_OUT = {
    "handshake": ["a pair of people clasp {hand} hands in greeting.", "the two meet and shake on it."],
    "hug": ["two people squeeze each other in a big embrace.", "the pair embrace each other closely."],
    "high_five": ["the pair slap raised palms together.", "two people smack their raised hands together."],
    "wave": ["the pair signal hello to each other with raised hands.", "two people far apart wave at one another."],
    "bow": ["the pair lean forward to greet each other respectfully.", "two people bend their upper bodies towards each other in greeting."],
    "push": ["someone forcefully shoves the other person backwards.", "one pushes hard against the other's chest."],
    "punch": ["someone delivers a blow to the other's midsection.", "one hits the other hard in the stomach."],
    "kick": ["someone swings a leg at the other person.", "one sends a foot towards the other."],
    "dance": ["the pair twirl together hand in hand.", "holding hands, the two rotate together in a dance."],
    "approach": ["the pair move closer until they stand face to face.", "two people head towards one another and halt."],
    "clap": ["the pair slap their palms together in rhythm.", "two people strike each other's palms in a game."],
    "point": ["someone gestures at the other with an outstretched finger.", "one indicates the other with an extended arm."],
    "circle": ["the pair orbit each other with raised fists.", "two fighters move around one another, guarding."],
    "pat_shoulder": ["someone gently taps the other's shoulder in support.", "one softly slaps the other's shoulder twice."],
    "hand_over": ["someone gives the other person a thing.", "one passes over an item and the other grabs it."],
    "fist_bump": ["the pair knock their knuckles together.", "two people tap closed fists."],
    "celebrate": ["the pair cheer with hands thrown upwards.", "two people rejoice with their arms lifted."],
}

VAL_PARAPHRASES = {
    "handshake": ["the two grip each other's hand and shake it up and down.", "two people seal a deal with a handshake."],
    "hug": ["the two throw their arms around each other.", "two friends hold each other tight in their arms."],
    "high_five": ["the two jump to slap hands up high.", "two people hit their open hands together above their heads."],
    "wave": ["the two lift a hand and swing it side to side at each other.", "two people greet each other from afar by waving."],
    "bow": ["the two lower their heads and torsos to each other.", "two people show respect with a deep bow."],
    "push": ["someone thrusts both hands into the other and drives them back.", "the two stand close and one shoves the other away."],
    "punch": ["someone throws a fist into the other's belly.", "the first hits the second in the stomach with a fist."],
    "kick": ["someone lashes out with a foot at the other.", "the first lifts a leg and strikes at the second with a kick."],
    "dance": ["the two join hands and spin around each other.", "two people dance together hand in hand."],
    "approach": ["the two stroll towards each other and stop when they meet.", "two people close the distance and stand in front of each other."],
    "clap": ["the two tap their palms against each other's in a clapping game.", "two people clap their hands against each other's."],
    "point": ["someone aims a finger at the other person.", "the first stretches out an arm and points at the second."],
    "circle": ["the two fighters sidestep around each other, fists up.", "two people walk around one another with their guard raised."],
    "pat_shoulder": ["someone rests a hand on the other's shoulder and pats it.", "the first pats the second's shoulder kindly."],
    "hand_over": ["someone hands the other person an object, who takes it.", "the first passes something to the second."],
    "fist_bump": ["the two press their fists together.", "two people greet each other by touching fists."],
    "celebrate": ["the two throw their arms up in celebration.", "two people cheer, raising both hands high."],
}
"""Paraphrases of a second, independent wording, neither training texts nor `HELD_OUT`: the set on
which the handling of new wording is chosen (`--texts val_paraphrase`), so that `HELD_OUT` is
measured once, after choosing."""


def fill(template: str, hand: str) -> str:
    return template.replace("{hand}", hand)


def filled(table: dict[str, list[str]]) -> list[tuple[str, str]]:
    """(kind, text) of every template of a table, once, or once per hand where it names one."""
    return [(kind, fill(t, hand)) for kind, ts in table.items() for t in ts for hand in (("right", "left") if "{hand}" in t else ("right",))]


def training_texts() -> list[str]:
    """Every training phrasing the library's clips carry."""
    return [t for _, t in filled(TRAIN)]



MORE_TRAIN = {
    "handshake": [
        "a handshake between two people.",
        "two friends meet and shake hands.",
        "the man extends a {hand} hand, and the woman grips it and shakes.",
        "two colleagues close a deal with a handshake.",
        "a person holds out a hand; the other takes it and shakes it up and down.",
        "both people clasp {hand} hands and pump them a few times.",
        "two people meet in the middle and shake hands politely.",
        "someone offers a hand to the other person, who shakes it.",
        "the pair grasp each other's hand in greeting.",
        "two business partners shake hands firmly.",
        "they take each other by the {hand} hand and shake.",
        "one person greets the other by shaking hands.",
    ],
    "hug": [
        "a hug between two people.",
        "two friends embrace each other tightly.",
        "one person puts both arms around the other.",
        "the two people hold each other close in a hug.",
        "two people step together and embrace.",
        "someone gives the other person a big bear hug.",
        "two people embrace warmly and then step apart.",
        "one person hugs the other around the back.",
        "the two friends greet each other with an embrace.",
        "two people lean in and wrap each other in their arms.",
        "one person pulls the other into a hug.",
    ],
    "high_five": [
        "a high five between two people.",
        "two friends slap their raised palms together.",
        "one person holds up a {hand} palm and the other hits it.",
        "two people jump to a high five.",
        "someone raises a hand for a high five and the other meets it.",
        "two teammates high five each other.",
        "they give each other a {hand}-handed high five.",
        "two people clap raised palms in a high five.",
        "one person slaps the other's lifted hand.",
        "the pair celebrate a success by hitting their palms together up high.",
        "two people lift their arms and tap their palms together overhead.",
    ],
    "wave": [
        "two people wave at each other.",
        "one person waves hello and the other waves in return.",
        "two friends wave goodbye to each other.",
        "someone raises a {hand} hand and waves to the other person.",
        "two people standing apart wave their arms at each other.",
        "one person waves and the other person waves back.",
        "they raise their hands and wave to say hi.",
        "a person waves at a friend, who waves back.",
        "both people lift a hand and wave it from side to side.",
        "two people greet each other with a friendly wave.",
        "one person waves the {hand} hand to the other.",
    ],
    "bow": [
        "two people bow.",
        "one person bows and the other bows in return.",
        "the two people lower their heads and bend at the waist.",
        "two people bow deeply to each other.",
        "a person bends the upper body forward to greet the other.",
        "both people bow politely as a greeting.",
        "two people exchange bows.",
        "someone bows to the other person, who bows too.",
        "they bend forward in a bow, then stand up straight.",
        "two people greet each other in the japanese way with a bow.",
        "one person makes a polite bow and the other returns the gesture.",
        "the pair bow their heads and torsos towards each other.",
    ],
    "push": [
        "a person pushes the other.",
        "one person pushes the other away with force.",
        "one person thrusts both hands into the other's chest.",
        "a person pushes another person, who loses balance and steps back.",
        "one person angrily pushes the other.",
        "someone gives the other person a hard shove.",
        "one person pushes against the other's shoulders and the other moves back.",
        "the first person pushes the second away.",
        "one person pushes the other, who takes a few steps backwards.",
        "a man shoves a woman, and she staggers back.",
        "one person pushes the other person out of the way.",
    ],
    "punch": [
        "a person punches the other.",
        "someone hits the other person with a {hand} fist.",
        "one person punches the other in the stomach.",
        "one person delivers a punch to the other's belly.",
        "a person throws a punch and the other bends over.",
        "one person strikes the other with a fist.",
        "one person swings a {hand} fist into the other person's body.",
        "someone punches the other, who hunches forward.",
        "one fighter punches the other in the midsection.",
        "one person hits the other hard with a punch.",
        "one person attacks the other with a punch to the torso.",
        "a person jabs the other person with the {hand} fist.",
    ],
    "kick": [
        "a person kicks the other.",
        "someone kicks the other person with a {hand} foot.",
        "one person swings a leg and kicks at the other.",
        "one person delivers a kick to the other.",
        "a person kicks towards the other person's body.",
        "one fighter kicks the other.",
        "one person lifts the {hand} leg and kicks the other person.",
        "someone kicks out at the other, who backs away.",
        "one person attacks the other with a kick.",
        "one person stands on one leg and kicks forward at the other.",
        "a person kicks the other person, who recoils.",
        "one person kicks at the other's legs.",
    ],
    "dance": [
        "two people dance together.",
        "a couple dances hand in hand.",
        "the pair dance and turn together.",
        "two partners hold hands and dance.",
        "two people dance side to side with their hands joined.",
        "someone takes the other's hands and they dance.",
        "two people spin slowly together while holding hands.",
        "the two people share a dance.",
        "two friends dance together holding hands.",
        "they dance together, stepping and turning.",
    ],
    "approach": [
        "two people walk to each other.",
        "two people come towards each other and stop.",
        "the two people walk closer until they face each other.",
        "two people walk up to each other and stand.",
        "two people move towards each other from a distance.",
        "someone walks towards the other person, who walks towards them too.",
        "two people meet by walking towards each other.",
        "two people start far apart and walk together.",
        "the two people step forward and meet.",
        "two friends walk over to each other.",
        "they approach one another and come to a stop.",
        "two people close the distance between them by walking.",
    ],
    "clap": [
        "the two people clap their palms together.",
        "two friends play a hand clapping game.",
        "two people clap in rhythm with each other.",
        "two people smack their palms together repeatedly.",
        "they clap their own hands, then each other's.",
        "two people face each other and clap together.",
        "two people do a clapping routine together.",
        "two people pat their palms together in time.",
        "the two people clap hands several times.",
    ],
    "point": [
        "a person points at the other.",
        "someone points at the other person.",
        "one person points a {hand} finger at the other.",
        "one person raises an arm and points at the other.",
        "a person points at another person, who puts the hands up.",
        "one person points straight at the other.",
        "someone points accusingly at the other person.",
        "one person lifts the {hand} arm and points towards the other.",
        "a person points at the other, who reacts by raising the arms.",
        "one person singles out the other by pointing.",
        "one person points directly at the other person.",
    ],
    "circle": [
        "two people circle each other.",
        "two fighters circle around each other.",
        "two people walk around each other in a ring.",
        "the two people sidestep in a circle, fists up.",
        "two people move in a circle with their guard raised.",
        "two boxers move around one another.",
        "two people circle each other, ready to fight.",
        "two people orbit each other in a fighting stance.",
        "the two fighters step around each other, watching each other.",
        "two people move sideways around each other with fists up.",
        "they circle one another, hands raised to fight.",
        "two opponents circle each other before a fight.",
    ],
    "pat_shoulder": [
        "a person pats the other's shoulder.",
        "someone pats the other person on the shoulder.",
        "one person gives the other a pat on the shoulder.",
        "one person lays a {hand} hand on the other's shoulder.",
        "a person taps the other on the shoulder.",
        "one person pats the other's shoulder to comfort them.",
        "one person reaches over and pats the other.",
        "someone gives the other a friendly pat on the shoulder.",
        "one person touches the other's shoulder and pats it gently.",
        "a person pats the other on the back of the shoulder.",
        "one person places a hand on the other's shoulder and taps it.",
        "one person pats the other with the {hand} hand.",
    ],
    "hand_over": [
        "a person hands something to the other.",
        "one person passes the other a thing.",
        "one person hands over an item to the other.",
        "a person gives the other person something, who takes it.",
        "one person holds out an object and the other grabs it.",
        "someone passes something to the other person's hand.",
        "one person gives a small object to the other.",
        "one person hands the other a package with the {hand} hand.",
        "a person reaches out and hands the other an object.",
        "one person offers an item and the other accepts it.",
        "one person delivers something into the other's hands.",
    ],
    "fist_bump": [
        "a fist bump between two people.",
        "two people fist bump.",
        "two friends bump fists.",
        "someone holds out a fist and the other bumps it.",
        "one person extends a {hand} fist and the other taps it.",
        "two people knock their knuckles together.",
        "they bump their {hand} fists together.",
        "one person offers a fist and the other meets it with a fist.",
        "two people exchange a fist bump.",
    ],
    "celebrate": [
        "two people celebrate.",
        "two people celebrate with their arms raised.",
        "two friends celebrate a win together.",
        "the two people raise their fists in the air and celebrate.",
        "two people cheer and lift their arms.",
        "two people celebrate, arms high above their heads.",
        "two teammates celebrate a victory.",
        "both people raise their hands in triumph.",
        "two people jump for joy with their arms up.",
        "they celebrate with both hands raised high.",
        "two people throw their hands in the air in celebration.",
        "two people lift their arms and cheer together.",
    ],
}
"""More training phrasings per kind, written apart from `HELD_OUT` and `VAL_PARAPHRASES`
(none is either's text, nor within cosine 0.9 of one in MiniLM's space). The library's clips carry `TRAIN`'s only; `dit train --phrasings S`
draws a window's text from both tables (`phrasing_pool`) in a share S of the windows, so
the condition is learnt on more ways of saying each kind."""


def phrasing_pool(kind: str, hand: str | None) -> list[str]:
    """Every training phrasing of `kind` (`TRAIN` and `MORE_TRAIN`), `{hand}` filled with
    `hand`; with `hand` None (a clip whose texts do not say which hand), those that name none."""
    templates = TRAIN.get(kind, []) + MORE_TRAIN.get(kind, [])
    if hand is None:
        return [t for t in templates if "{hand}" not in t]
    return [fill(t, hand) for t in templates]


def hand_of(texts: list[str]) -> str | None:
    """The hand a clip's texts name ("right" / "left"), or None where none names one."""
    for t in texts:
        words = t.replace("-", " ").replace(".", " ").split()
        for hand in ("right", "left"):
            if hand in words:
                return hand
    return None
